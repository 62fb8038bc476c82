"""The sample bag in bags/: a short synthetic drive, made with the project's own synthetic world.

KITTI-like camera (416 px wide), a 64-beam LiDAR-like scan in a mounted ``velodyne`` frame, /tf_static
between them, and /odom with a pitch oscillation as from braking and bumps; every frame is rendered at the
pitch /odom reports. Regenerate with ``gvdepth make-sample-bag bags/sample_synthetic``.
"""
from __future__ import annotations

from pathlib import Path

from gvdepth_core.data.synthetic import SyntheticWorld

from .convert import write_samples


def sample_world(frames: int = 12, width: int = 416) -> SyntheticWorld:
    return SyntheticWorld("kitti", frames, width=width, seed=7, lidar=True, pitch_jitter_deg=0.05,
                          pitch_oscillation_deg=0.6, oscillation_period_s=1.2)


def write_sample_bag(out: str | Path, frames: int = 12, width: int = 416) -> Path:
    world = sample_world(frames, width)
    write_samples(world, out, "mcap", pitch_change=world.pitch_change)
    return Path(out)
