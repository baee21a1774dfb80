"""Transports: frames in and commands out (in-process, Zenoh, ROS 2)."""
