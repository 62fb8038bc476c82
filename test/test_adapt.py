"""gvdepth_core.adapt and `gvdepth adapt`: a camera-only bag with /tf, adapted from a stand-in bundled model."""
import json
import math

import numpy as np
import pytest
import torch

from gvdepth_core.adapt import AdaptError, split_frames
from gvdepth_core.data.egomotion import PoseTrack
from gvdepth_core.data.synthetic import SyntheticWorld
from gvdepth_core.geometry import rigid_transform
from gvdepth_ros.bags.convert import write_samples
from gvdepth_ros.cli import main


def test_the_split_is_by_time_and_leaves_each_part_two_frames():
    assert split_frames(10) == ((0, 7), (8, 9))
    assert split_frames(4) == ((0, 1), (2, 3))
    assert split_frames(100, 0.5) == ((0, 49), (50, 99))
    with pytest.raises(AdaptError, match="at least 4 frames"):
        split_frames(3)
    with pytest.raises(AdaptError, match="share"):
        split_frames(10, 1.0)


@pytest.fixture
def bundled(tmp_path, monkeypatch):
    """A tiny model standing in for the bundled one, carrying a small recipe as the bundled model carries its own."""
    from gvdepth_core import checkpoint
    from gvdepth_core.model import build_model

    torch.manual_seed(0)
    model = build_model(backbone="tiny", encoder_weights=None)
    recipe = {"model": {"backbone": "tiny", "encoder_weights": None}, "height_range": [32, 40], "batch_size": 2,
              "accumulate": 1, "data": [{"format": "kitti-object", "root": "unused", "weight": 2.0},
                                        {"format": "synthetic", "preset": "kitti", "count": 2, "width": 96}]}
    path = checkpoint.save_checkpoint(tmp_path / "bundled.pt", model, extra={"train_config": recipe})
    monkeypatch.setattr(checkpoint, "bundled_checkpoint", lambda: path)
    return path


def camera_only_bag(path, ego_motion=True, count=6):
    samples = SyntheticWorld("kitti", count, width=96, seed=3)[:]
    for i, sample in enumerate(samples):
        sample.stamp_ns = (i + 1) * 100_000_000
    track = PoseTrack(tuple(s.stamp_ns for s in samples),
                      tuple(rigid_transform([0, 0, 0.5 * i], [0, 0, 0, 1]) for i in range(count)))
    write_samples(samples, path, lidar=False, ego_motion=track if ego_motion else None)
    return path


def test_adapt_trains_on_the_first_frames_and_reports_the_rest_before_and_after(tmp_path, bundled, capsys):
    bag = camera_only_bag(tmp_path / "robot")
    assert main(["adapt", str(bag), "--camera-height", "1.65", "--out-dir", str(tmp_path / "out"), "--steps", "2"]) == 0
    report = json.loads((tmp_path / "out" / "adapt.json").read_text())
    assert report["adapted_frames"] == [0, 3] and report["report_frames"] == [4, 5]  # 6 frames: 2 kept to report on
    assert report["steps"] == 2 and "/tf" in report["ego_motion"]
    for when in ("before", "after"):
        assert math.isfinite(report[when]["photometric"]) and report[when]["photometric_frames"] >= 1
    card = (tmp_path / "out" / "MODEL_CARD.md").read_text()
    assert "without LiDAR" in card and f"{report['before']['photometric']:.4f}" in card
    from gvdepth_core.checkpoint import read_checkpoint

    state = read_checkpoint(tmp_path / "out" / "last.pt")
    assert state["extra"]["train_config"]["loss_weights"]["photo"] > 0
    from gvdepth_core.quantize import read_calibration

    # the node's INT8 default runs the adapted model: its calibration is its own, from the adapted frames
    calibration = read_calibration(tmp_path / "out" / "last.pt")
    assert len(calibration["frames"]) == 4 and report["int8_calibration"].endswith("last.int8.json")
    assert "INT8 calibration" in card
    assert "photometric error on frames" in capsys.readouterr().out


def test_adapt_refuses_a_bag_without_ego_motion_and_names_what_is_missing(tmp_path, bundled):
    bag = camera_only_bag(tmp_path / "still", ego_motion=False)
    with pytest.raises(SystemExit, match=r"has no ego-motion: no /tf .* no --odom-topic .* its topics: "
                                         r"/camera/camera_info, /camera/image_raw"):
        main(["adapt", str(bag), "--out-dir", str(tmp_path / "out")])
    with pytest.raises(SystemExit, match="--odom-topic /odom is not in the bag"):
        main(["adapt", str(bag), "--odom-topic", "/odom", "--out-dir", str(tmp_path / "out")])
