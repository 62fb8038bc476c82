"""Bag tools built on rosbags and mcap (no rclpy): reading and writing, static TF, replay, frames as samples.

Importing the package registers the ``bag`` data format, so training configs and the tools can name bags."""
from gvdepth_core.data import EXTRA_FORMATS

from .frames import BagSamples

EXTRA_FORMATS["bag"] = BagSamples
