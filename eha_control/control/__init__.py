"""The control core, ROS-free: the tracking laws, the disturbance estimators, the reference."""

__all__ = ["controller", "design", "dob_response", "flow_adaptation", "observer", "paper_cases", "reference"]
