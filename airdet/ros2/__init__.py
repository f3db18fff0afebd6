"""The ROS 2 node (rclpy from the PyPI wheels): ``airdet-ros2``, several cameras, classes taught while it runs."""
