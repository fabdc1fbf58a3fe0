"""Thin ROS 2 node shells around the eha_control core."""
