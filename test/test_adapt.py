"""gvdepth_core.adapt and `gvdepth adapt`: a camera-only bag with /tf, adapted from a stand-in bundled model."""
import json
import math

import numpy as np
import pytest
import torch

from gvdepth_core.adapt import AdaptError, split_frames
from gvdepth_core.geometry.poses import PoseTrack
from gvdepth_core.data.synthetic import SyntheticWorld
from gvdepth_core.geometry.formulas import rigid_transform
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
    from gvdepth_core.inference import checkpoint
    from gvdepth_core.model import build_model

    torch.manual_seed(0)
    model = build_model(backbone="tiny", encoder_weights=None)
    recipe = {"model": {"backbone": "tiny", "encoder_weights": None}, "height_range": [32, 40], "batch_size": 2,
              "accumulate": 1, "data": [{"format": "kitti-object", "root": "unused", "weight": 2.0},
                                        {"format": "synthetic", "preset": "kitti", "count": 2, "width": 96}]}
    path = checkpoint.save_checkpoint(tmp_path / "bundled.pt", model, extra={"train_config": recipe})
    monkeypatch.setattr(checkpoint, "bundled_checkpoint", lambda: path)
    return path


def camera_only_bag(path, ego_motion=True, count=6, right_baseline_m=None):
    samples = SyntheticWorld("kitti", count, width=96, seed=3)[:]
    for i, sample in enumerate(samples):
        sample.stamp_ns = (i + 1) * 100_000_000
    if right_baseline_m:
        from test_bags_robot import with_right_cameras

        samples = with_right_cameras(samples, right_baseline_m)
    track = PoseTrack(tuple(s.stamp_ns for s in samples),
                      tuple(rigid_transform([0, 0, 0.5 * i], [0, 0, 0, 1]) for i in range(count)))
    write_samples(samples, path, lidar=False, ego_motion=track if ego_motion else None)
    return path


def test_a_candidate_beats_the_input_only_when_every_held_out_check_agrees():
    from gvdepth_core.adapt import beats

    reference = {"photometric": 0.1140, "tae": 0.122, "ground": 0.020}
    assert beats({"photometric": 0.1100, "tae": 0.120, "ground": 0.021}, reference)[0]
    # the case: the photometric error fell half a percent while the depth got noisier (TAE up)
    better, why = beats({"photometric": 0.1134, "tae": 0.170, "ground": 0.020}, reference)
    assert not better and "TAE" in why
    better, why = beats({"photometric": 0.1138, "tae": 0.100, "ground": 0.010}, reference)
    assert not better and "under 0.5% better" in why
    better, why = beats({"photometric": 0.1000, "tae": 0.120, "ground": 0.040}, reference)
    assert not better and "ground" in why
    assert not beats({"photometric": None, "tae": 0.1, "ground": 0.0}, reference)[0]


def still_camera_bag(path, count=6):
    """A camera that never moves: warping a neighbour by the ego-motion is the identity whatever the depth, so the
    held-out photometric error is the same for every model and nothing can beat the input."""
    samples = SyntheticWorld("kitti", count, width=96, seed=3)[:]
    for i, sample in enumerate(samples):
        sample.stamp_ns = (i + 1) * 100_000_000
    track = PoseTrack(tuple(s.stamp_ns for s in samples), tuple(rigid_transform([0, 0, 0], [0, 0, 0, 1])
                                                                for _ in range(count)))
    write_samples(samples, path, lidar=False, ego_motion=track)
    return path


def test_adapt_keeps_the_input_and_exits_non_zero_where_nothing_can_help(tmp_path, bundled, capsys):
    bag = still_camera_bag(tmp_path / "still")
    out = tmp_path / "out"
    assert main(["adapt", str(bag), "--camera-height", "1.65", "--out-dir", str(out), "--steps", "4"]) == 1
    report = json.loads((out / "adapt.json").read_text())
    assert report["kept_input"] and report["model"] is None and not (out / "model.pt").exists()
    assert report["adapted_frames"] == [0, 3] and report["report_frames"] == [4, 5]  # 6 frames: 2 held out
    assert report["after"] == report["before"] and math.isfinite(report["before"]["photometric"])
    assert [h["step"] for h in report["history"]] and not any(h["beats_input"] for h in report["history"])
    assert all("under 0.5% better" in h["why"] for h in report["history"])
    card = (out / "MODEL_CARD.md").read_text()
    assert "the input model kept" in card and f"{report['before']['photometric']:.4f}" in card
    assert "no step beat the input model" in capsys.readouterr().err


def test_adapt_keeps_the_best_step_stops_early_and_calibrates_it(tmp_path, bundled, monkeypatch, capsys):
    from gvdepth_core import adapt as adapt_module

    verdicts = iter([True, False, False, False, False, False])  # the first evaluation beats the input, none after
    monkeypatch.setattr(adapt_module, "beats", lambda candidate, reference: (next(verdicts), "stand-in"))
    bag = camera_only_bag(tmp_path / "robot")
    out = tmp_path / "out"
    assert main(["adapt", str(bag), "--camera-height", "1.65", "--out-dir", str(out), "--steps", "40"]) == 0
    report = json.loads((out / "adapt.json").read_text())
    assert not report["kept_input"] and report["chosen_step"] == report["history"][0]["step"]
    # every 5 steps; patience 3: three evaluations without a better step end the run at step 20 of its 40
    assert len(report["history"]) == 4 and report["steps"] == 20 and report["steps_planned"] == 40
    assert "/tf" in report["ego_motion"]
    from gvdepth_core.inference.checkpoint import read_checkpoint
    from gvdepth_core.inference.quantize import read_calibration

    chosen = read_checkpoint(out / "model.pt")
    assert chosen["extra"]["step"] == report["chosen_step"]
    # the node's INT8 default runs the chosen model: its calibration is its own, from the adapted frames
    assert len(read_calibration(out / "model.pt")["frames"]) == 4
    assert "model:" in capsys.readouterr().out and "INT8 calibration" in (out / "MODEL_CARD.md").read_text()


def test_adapt_scales_its_steps_with_the_frames_adapted_on():
    from gvdepth_core.adapt import adapt_steps

    assert adapt_steps(5) == 60 and adapt_steps(31) == 186 and adapt_steps(1000) == 400


def test_adapt_refuses_a_bag_without_ego_motion_and_names_what_is_missing(tmp_path, bundled):
    bag = camera_only_bag(tmp_path / "still", ego_motion=False)
    with pytest.raises(SystemExit, match=r"has no ego-motion: no /tf .* no --odom-topic .* its topics: "
                                         r"/camera/camera_info, /camera/image_raw"):
        main(["adapt", str(bag), "--out-dir", str(tmp_path / "out")])
    with pytest.raises(SystemExit, match="--odom-topic /odom is not in the bag"):
        main(["adapt", str(bag), "--odom-topic", "/odom", "--out-dir", str(tmp_path / "out")])


def test_with_a_right_camera_a_candidate_must_also_beat_the_input_against_stereo_depth():
    from gvdepth_core.adapt import beats, selection_key

    reference = {"photometric": 0.1140, "tae": 0.122, "ground": 0.020, "stereo": 0.200}
    better, why = beats({"photometric": 0.1100, "tae": 0.120, "ground": 0.021, "stereo": 0.180}, reference)
    assert better and "stereo" in why
    better, why = beats({"photometric": 0.1000, "tae": 0.120, "ground": 0.020, "stereo": 0.199}, reference)
    assert not better and "stereo A.Rel" in why  # a lower photometric error does not make up for it
    better, why = beats({"photometric": 0.1145, "tae": 0.120, "ground": 0.020, "stereo": 0.150}, reference)
    assert not better and "photometric" in why  # nor SGM agreement for the photometric error
    # drive 0005's case: 12% nearer SGM, TAE down, but the road 0.009 off the plane (and worse on the LiDAR)
    better, why = beats({"photometric": 0.1000, "tae": 0.085, "ground": 0.029, "stereo": 0.175}, reference)
    assert not better and "ground" in why
    assert selection_key({"photometric": 0.1, "stereo": 0.3}) == 0.3 and selection_key({"photometric": 0.1}) == 0.1


def test_adapt_uses_the_right_camera_a_bag_has_and_leaves_it_out_when_told(tmp_path, bundled, capsys):
    bag = camera_only_bag(tmp_path / "stereo", right_baseline_m=0.54)
    out = tmp_path / "out"
    main(["adapt", str(bag), "--image-topic", "/camera/image_raw", "--camera-height", "1.65", "--out-dir", str(out),
          "--steps", "5"])
    report = json.loads((out / "adapt.json").read_text())
    assert report["stereo"] and "stereo" in report["before"] and all("stereo" in h for h in report["history"])
    assert "/camera_right/image_raw as the right camera" in capsys.readouterr().out
    assert "SGM stereo depth" in (out / "MODEL_CARD.md").read_text()
    main(["adapt", str(bag), "--image-topic", "/camera/image_raw", "--camera-height", "1.65", "--out-dir", str(out),
          "--steps", "5", "--no-stereo"])
    report = json.loads((out / "adapt.json").read_text())
    assert not report["stereo"] and report["before"]["stereo"] is None
