"""GVDepth core: metric monocular depth for ground vehicles, with no ROS dependency."""
import os
from pathlib import Path

__version__ = "0.1.0"

#: The camera height (m) assumed where none is given: the node's, every tool's and a bare Camera's default
#: (here, so that the ROS side's settings read it without importing torch).
DEFAULT_CAMERA_HEIGHT_M = 1.65


def cache_dir() -> Path:
    """Where GVDepth keeps what it can rebuild (exported graphs; rendered synthetic frames, under ``synthetic/``):
    ``$GVDEPTH_CACHE_DIR``, else ``$XDG_CACHE_HOME/gvdepth``, else ``~/.cache/gvdepth``."""
    root = os.environ.get("GVDEPTH_CACHE_DIR")
    if root:
        return Path(root)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "gvdepth"
