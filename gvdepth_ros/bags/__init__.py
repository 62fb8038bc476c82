"""Bag tools built on rosbags and mcap (no rclpy): static TF, and (to come) replay, calibration, conversion."""
