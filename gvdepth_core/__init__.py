"""GVDepth core: metric monocular depth for ground vehicles, with no ROS dependency."""
__version__ = "0.1.0"

#: The camera height (m) assumed where none is given: the node's, every tool's and a bare Camera's default
#: (here, so that the ROS side's settings read it without importing torch).
DEFAULT_CAMERA_HEIGHT_M = 1.65
