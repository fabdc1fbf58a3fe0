"""The control core, ROS-free: the tracking laws, the disturbance estimators, the reference."""
