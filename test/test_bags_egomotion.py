"""gvdepth_ros.bags.egomotion: a bag's ego-motion from /tf or odometry, against the track it was written from."""
import math

import numpy as np
import pytest

from gvdepth_core.data.base import VideoFrames
from gvdepth_core.geometry.poses import EgoMotionError, PoseTrack
from gvdepth_core.data.synthetic import SyntheticWorld
from gvdepth_core.geometry.formulas import rigid_transform
from gvdepth_ros.bags.convert import write_samples
from gvdepth_ros.bags.frames import BagSamples
from gvdepth_ros.bags.io import BagWriter

#: the camera mounted 1.2 m forward and 1.5 m up on base_link, looking ahead (optical z = base x)
MOUNT = np.array([[0, 0, 1, 1.2], [-1, 0, 0, 0], [0, -1, 0, 1.5], [0, 0, 0, 1]], float)


@pytest.fixture(scope="module")
def frames():
    samples = SyntheticWorld("kitti", 4, width=96, seed=0)[:]
    for i, sample in enumerate(samples):
        sample.stamp_ns = (i + 1) * 100_000_000
    # world_from_camera: driving along the optical axis 0.5 m a frame while turning 2° a frame
    poses = [rigid_transform([0.0, 0.0, 0.5 * i], [0.0, math.sin(math.radians(i)), 0.0, math.cos(math.radians(i)), ])
             for i in range(4)]
    return samples, PoseTrack(tuple(s.stamp_ns for s in samples), tuple(poses))


def test_tf_gives_back_the_camera_track_it_was_written_from(tmp_path, frames):
    samples, track = frames
    write_samples(samples, tmp_path / "tf", lidar=False, ego_motion=track, camera_mount=MOUNT)
    bag = BagSamples(tmp_path / "tf", lidar=False)
    read = bag.ego_motion()
    assert "odom" in read.source
    for stamp in track.stamps_ns:
        np.testing.assert_allclose(read.at(stamp), track.at(stamp), atol=1e-6)
    video = list(VideoFrames(bag, (-1, 1)))  # streamed once, each frame with its neighbours
    assert [len(s.sources) for s in video] == [1, 2, 2, 1]
    np.testing.assert_allclose(video[1].sources[1].source_from_target, track.motion(samples[1].stamp_ns, samples[2].stamp_ns),
                               atol=1e-6)
    assert all(np.isnan(s.depth).all() for s in video)  # camera only


def test_odometry_and_the_static_mount_give_the_same_track(tmp_path, frames):
    samples, track = frames
    path = tmp_path / "odom"
    with BagWriter(path) as bag:
        bag.static_transform("/tf_static", "base_link", "camera_optical", MOUNT, samples[0].stamp_ns)
        for sample in samples:
            body = track.at(sample.stamp_ns) @ np.linalg.inv(MOUNT)
            bag.odometry("/odom", 0.0, sample.stamp_ns - 3_000_000, pose=body)
            bag.image("/camera/image_raw", sample.image, "rgb8", sample.stamp_ns, "camera_optical")
            bag.camera_info("/camera/camera_info", sample.camera, sample.stamp_ns, "camera_optical")
    read = BagSamples(path, lidar=False, odom_topic="/odom").ego_motion()
    for stamp in track.stamps_ns[1:]:  # odometry 3 ms before each image: interpolated between two messages
        np.testing.assert_allclose(read.at(stamp)[:3, 3], track.at(stamp)[:3, 3], atol=0.02)
    assert BagSamples(path, lidar=False).ego_motion() is None  # no /tf, no odometry topic named: none


def test_a_tf_tree_that_does_not_reach_the_camera_is_named(tmp_path, frames):
    samples, track = frames
    path = tmp_path / "detached"
    with BagWriter(path) as bag:
        for sample in samples:
            bag.static_transform("/tf", "odom", "base_link", np.eye(4), sample.stamp_ns)
            bag.image("/camera/image_raw", sample.image, "rgb8", sample.stamp_ns, "camera_optical")
            bag.camera_info("/camera/camera_info", sample.camera, sample.stamp_ns, "camera_optical")
    with pytest.raises(EgoMotionError, match="connects to 'camera_optical'"):
        BagSamples(path, lidar=False).ego_motion()
