"""GVDepth ROS 2 layer: the node, message conversions, bag tools and the ``gvdepth`` CLI.

Only ``node.py`` imports rclpy, so that the CLI and bag tools work without a ROS install.
"""
