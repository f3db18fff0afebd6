"""The ROS node (``airdet-ros``): detections on a camera topic, classes added at run time.

``core`` is transport-free (frames in, detections out, run-time classes, a persisted bank) and is what an rclpy node
would wrap too; ``node`` is the ROS 1 (rospy) wrapper and the only module of the package that imports rospy.
"""
