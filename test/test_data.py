import numpy as np
import pytest

from conftest import SHARED_DATA, require_shared
from gvdepth_core.data.ddad import DDADScene
from gvdepth_core.data.kitti import KittiObject
from gvdepth_core.geometry.formulas import project_points

DDAD_SCENE = SHARED_DATA / "ddad_format" / "test_scene" / "scene_01"


def test_kitti_object_reader_projects_lidar_into_every_frame(kitti_object):
    data = KittiObject(kitti_object.parent)  # the parent of training/ works too
    assert len(data) == 12
    sample = data[0]
    assert sample.image.shape == (370, 1224, 3) and sample.image.dtype == np.uint8
    assert (sample.camera.width, sample.camera.height) == (1224, 370)
    valid = sample.valid
    assert 10_000 < valid.sum() < 25_000
    assert 1.0 < np.nanmin(sample.depth) and np.nanmax(sample.depth) < 90.0
    # the depth image holds each projected return at its pixel
    u, v, z = project_points(sample.lidar_in_camera(), sample.camera)
    inside = (z > 0) & (u > -0.5) & (u < 1223.5) & (v > -0.5) & (v < 369.5)
    rows, cols = np.rint(v[inside]).astype(int), np.rint(u[inside]).astype(int)
    assert (sample.depth[rows, cols] <= z[inside] + 1e-4).all(), "nearest return per pixel"


def test_ddad_reader_reads_the_front_camera_with_its_extrinsics():
    data = DDADScene(require_shared(DDAD_SCENE))
    assert len(data) == 3
    sample = data[0]
    assert sample.image.shape == (1216, 1936, 3)
    assert sample.camera.fx == pytest.approx(2167.69, abs=0.01)
    assert sample.valid.sum() > 3000
    camera_in_vehicle = data.extrinsics(data._frames[sample.name][2])["CAMERA_01"]
    assert camera_in_vehicle[2, 3] == pytest.approx(1.355, abs=0.001)
    # the optical axis points forward along the vehicle's x axis
    assert camera_in_vehicle[:3, 2] @ np.array([1.0, 0, 0]) > 0.99


def test_readers_reject_folders_of_another_layout(tmp_path):
    with pytest.raises(FileNotFoundError, match="not a KITTI object folder"):
        KittiObject(tmp_path)
    with pytest.raises(FileNotFoundError, match="no scene_"):
        DDADScene(tmp_path)


def test_kitti_raw_drive_uses_the_raw_calibration(tmp_path, kitti_object):
    """A drive laid out as KITTI raw (frames borrowed from the object set), calibrated by the raw calib files."""
    import shutil

    from gvdepth_core.data.kitti import KittiCalib, KittiRaw, read_velodyne

    calib_dir = require_shared(SHARED_DATA / "kitti_raw_calib" / "2011_09_26")
    date = tmp_path / "2011_09_26"
    drive = date / "2011_09_26_drive_0001_sync"
    (drive / "image_02" / "data").mkdir(parents=True)
    (drive / "velodyne_points" / "data").mkdir(parents=True)
    for name in ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt"):
        shutil.copy(calib_dir / name, date / name)
    for i, frame in enumerate(("000001", "000002")):
        shutil.copy(kitti_object / "image_2" / f"{frame}.png", drive / "image_02" / "data" / f"{i:010d}.png")
        shutil.copy(kitti_object / "velodyne" / f"{frame}.bin", drive / "velodyne_points" / "data" / f"{i:010d}.bin")
    (drive / "image_02" / "timestamps.txt").write_text("2011-09-26 13:02:25.964389445\n2011-09-26 13:02:26.068482070\n")
    data = KittiRaw(drive)
    assert len(data) == 2
    sample = data[1]
    assert sample.stamp_ns - data[0].stamp_ns == 104_092_625
    assert sample.camera.fx == pytest.approx(721.5377) and sample.camera.cx == pytest.approx(609.5593)
    # independent projection with the raw calibration: P_rect_02 · R_rect_00 · [R | T]
    raw = KittiCalib.read_raw(date)
    velo = read_velodyne(drive / "velodyne_points" / "data" / "0000000001.bin")
    rect = np.eye(4)
    rect[:3, :3] = raw.R0_rect
    proj = raw.P2 @ rect @ np.vstack([raw.Tr_velo_to_cam, [0, 0, 0, 1]]) @ np.c_[velo[:, :3], np.ones(len(velo))].T
    front = proj[2] > 1e-3
    u, v = proj[0, front] / proj[2, front], proj[1, front] / proj[2, front]
    inside = (np.rint(u) >= 0) & (np.rint(u) < 1242) & (np.rint(v) >= 0) & (np.rint(v) < 375)
    assert abs(int(sample.valid.sum()) - len(set(zip(np.rint(u[inside]).astype(int), np.rint(v[inside]).astype(int))))) == 0


def test_kitti_depth_gt_reader():
    from gvdepth_core.data.folder import KittiDepth

    data = KittiDepth(require_shared(SHARED_DATA / "kitti_depth_gt"))
    assert len(data) == 3
    sample = data[0]
    assert sample.camera.fx == pytest.approx(707.0493)
    assert sample.image.shape[:2] == sample.depth.shape
    assert 0.05 < sample.valid.mean() < 0.5 and np.nanmax(sample.depth) < 90


def test_generic_folder_reader_round_trips_npy_and_png_depth(tmp_path):
    import cv2

    from gvdepth_core.data.folder import DepthFolder

    (tmp_path / "images").mkdir()
    (tmp_path / "depth").mkdir()
    (tmp_path / "camera.yaml").write_text("fx: 500\nfy: 500\ncx: 32\ncy: 16\nheight_m: 0.4\npitch_rad: -0.02\n")
    depth = np.random.default_rng(0).uniform(1, 20, (32, 64)).astype(np.float32)
    cv2.imwrite(str(tmp_path / "images" / "a.png"), np.zeros((32, 64, 3), np.uint8))
    cv2.imwrite(str(tmp_path / "images" / "b.jpg"), np.zeros((32, 64, 3), np.uint8))
    np.save(tmp_path / "depth" / "a.npy", depth)
    cv2.imwrite(str(tmp_path / "depth" / "b.png"), np.round(depth * 256).astype(np.uint16))
    data = DepthFolder(tmp_path)
    assert data.names == ["a", "b"]
    np.testing.assert_array_equal(data[0].depth, depth)
    np.testing.assert_allclose(data[1].depth, depth, atol=1 / 512)
    assert data[0].camera.height_m == 0.4
    (tmp_path / "camera.yaml").write_text("fx: 500\n")
    with pytest.raises(ValueError, match="missing fy, cx, cy, height_m, pitch_rad"):
        DepthFolder(tmp_path)


def test_one_registry_names_every_reader_for_configs_and_the_cli():
    from gvdepth_core.data import dataset_formats, open_format
    from gvdepth_core.training import build_dataset
    from gvdepth_ros.bags import frames
    from gvdepth_ros.cli import data_format_names

    formats = dataset_formats()
    assert {"synthetic", "kitti-object", "kitti-raw", "kitti-depth", "folder", "ddad"} <= set(formats)
    assert all(cls.format_name == name for name, cls in formats.items())
    import gvdepth_ros.bags  # noqa: F401  (importing the package registers the format)
    assert dataset_formats()["bag"] is frames.BagSamples and data_format_names() == list(dataset_formats())
    assert len(build_dataset({"format": "synthetic", "count": 2, "width": 64})) == 2
    with pytest.raises(ValueError, match="unknown data format 'nope'; formats: synthetic, kitti-object"):
        open_format("nope")


def test_each_reader_recognises_its_own_folder_layout_and_no_other(tmp_path, kitti_object):
    """Folder detection lives in the readers (``recognise``): the tools open a folder by the reader that claims it."""
    from conftest import SHARED_DATA

    from gvdepth_core.data import recognise_folder
    from gvdepth_core.data.ddad import DDADScene
    from gvdepth_core.data.kitti import KittiObject, KittiRaw

    drive = SHARED_DATA / "kitti_raw" / "2011_09_26" / "2011_09_26_drive_sfnd_sync"
    scene = SHARED_DATA / "ddad_format" / "test_scene" / "scene_01"
    if not (drive.is_dir() and scene.is_dir()):
        pytest.skip("needs the shared KITTI raw drive and DDAD-format scene")
    cases = {kitti_object: KittiObject, kitti_object.parent: KittiObject, drive: KittiRaw, scene: DDADScene,
             scene.parent: DDADScene}
    for folder, reader in cases.items():
        found, root = recognise_folder(folder)
        assert found is reader and len(reader(root)) > 0, folder
        assert [cls for cls in (KittiObject, KittiRaw, DDADScene) if cls.recognise(folder) is not None] == [reader]
    assert recognise_folder(tmp_path) is None


def test_kitti_raw_tracklets_label_the_city_drive_where_its_lidar_sees_them(kitti_city_drive, tmp_path):
    """tracklet_labels.xml (3D boxes in the LiDAR frame) as image boxes: a van's box holds LiDAR returns at about
    its bottom centre's depth; the boxes feed copy-paste like kitti-object's labels."""
    from gvdepth_core.data.kitti import KittiRaw
    from gvdepth_core.training.copy_paste import cut_objects

    drive = KittiRaw(kitti_city_drive, tracklets=True)
    assert KittiRaw(kitti_city_drive)[0].boxes is None  # opt-in: a run's data do not change under it
    vans = 0
    for index in (0, 30, 60, 95):
        sample = drive[index]
        assert sample.boxes and all(0 <= b.truncated < 1 for b in sample.boxes)
        for box in sample.boxes:
            left, top, right, bottom = box.box
            assert 0 <= left < right <= sample.camera.width - 1 and 0 <= top < bottom <= sample.camera.height - 1
            if box.kind == "Van" and box.truncated == 0:
                patch = sample.depth[int(top):int(bottom) + 1, int(left):int(right) + 1]
                assert abs(np.nanmedian(patch) - box.depth_m) < 2.5, (index, box)
                vans += 1
    assert vans >= 4
    assert cut_objects(drive[30])  # objects to paste
    import shutil

    for sub, name in (("image_02/data", "0000000000.png"), ("velodyne_points/data", "0000000000.bin")):
        (tmp_path / sub).mkdir(parents=True)
        shutil.copy(kitti_city_drive / sub / name, tmp_path / sub / name)
    with pytest.raises(FileNotFoundError, match="tracklet_labels.xml"):
        KittiRaw(tmp_path, tracklets=True, calib_dir=kitti_city_drive.parent)
