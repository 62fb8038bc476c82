"""A bag read as a dataset: the same samples as the dataset it was converted from."""
from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from conftest import smoke_config
from gvdepth_core.data.kitti import KittiObject
from gvdepth_ros.bags.convert import write_samples
from gvdepth_ros.bags.frames import BagError, BagSamples
from gvdepth_ros.cli import main


@pytest.fixture(scope="module")
def converted(kitti_object, tmp_path_factory):
    samples = KittiObject(kitti_object)[:3]
    path = tmp_path_factory.mktemp("bag") / "drive"
    write_samples(samples, path, "mcap")
    return samples, path


def test_bag_samples_equal_the_converted_dataset(converted):
    samples, path = converted
    bag = BagSamples(path, height_m=1.65, pitch_rad=0.0)
    assert len(bag) == 3 and bag.skipped == []
    for original, sample in zip(samples, bag):
        np.testing.assert_array_equal(sample.image, original.image)
        assert (sample.camera.fx, sample.camera.cy, sample.camera.height_m) == pytest.approx(
            (original.camera.fx, original.camera.cy, 1.65))
        both = np.isfinite(original.depth)
        assert (np.isfinite(sample.depth) == both).mean() > 0.999  # float32 scans may move a rare point a pixel
        same = both & np.isfinite(sample.depth)
        np.testing.assert_allclose(sample.depth[same], original.depth[same], atol=1e-3)
    assert bag.load(bag.names[1]).stamp_ns == int(bag.names[1])


def test_a_bag_without_lidar_says_so(kitti_object, tmp_path):
    path = tmp_path / "no_lidar"
    write_samples([replace(s, lidar=None) for s in KittiObject(kitti_object)[:1]], path, "mcap")
    with pytest.raises(BagError, match="PointCloud2"):
        BagSamples(path)


def test_calibrate_and_evaluate_read_bags(converted, kitti_object, tiny_checkpoint, tmp_path, capsys):
    _, path = converted
    assert main(["calibrate", str(path), "--json", str(tmp_path / "bag.json")]) == 0
    assert main(["calibrate", f"kitti-object:{kitti_object}", "--json", str(tmp_path / "folder.json")]) == 0
    from_bag, from_folder = (json.loads((tmp_path / f"{n}.json").read_text()) for n in ("bag", "folder"))
    # the bag holds the first 3 frames of the folder's 12
    assert [f["height_m"] for f in from_bag["per_frame"]] == pytest.approx(
        [f["height_m"] for f in from_folder["per_frame"][:3]], abs=0.005)
    assert main(["evaluate", "--checkpoint", str(tiny_checkpoint), "--data", f"bag:{path}", "--params",
                 "params/kitti.yaml", "--inference-height", "64", "--json", str(tmp_path / "eval.json")]) == 0
    assert json.loads((tmp_path / "eval.json").read_text())["frames_scored"] == 3
    assert main(["convert", str(path), str(tmp_path / "again")]) == 0  # a bag converts like any dataset
    assert len(BagSamples(tmp_path / "again")) == 3


def test_a_training_config_can_name_a_bag(converted, tmp_path):
    _, path = converted
    config = smoke_config(tmp_path, f"[{{format: bag, paths: {path}, height_m: 1.65}}]")
    assert main(["train", "--config", str(config)]) == 0
    assert (tmp_path / "run" / "last.pt").is_file()
