"""GVDepth core: metric monocular depth for ground vehicles, with no ROS dependency."""
__version__ = "0.1.0"
