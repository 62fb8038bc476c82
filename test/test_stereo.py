"""Stereo (gvdepth_core/training/stereo.py) and the KITTI raw right camera: the warp at the baseline, SGM depth with its
left-right check, image_03 as PNG and JPEG."""
import cv2
import numpy as np
import pytest

from gvdepth_core.geometry.camera import Camera
from gvdepth_core.training.stereo import left_right_consistent, right_from_left, stereo_depth

CAMERA = Camera(500.0, 500.0, 199.5, 99.5, 400, 200, 1.6, 0.0)
BASELINE = 0.5


def texture(seed: int, shape=(200, 1200)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    noise = cv2.GaussianBlur(rng.uniform(0, 255, shape).astype(np.float32), (0, 0), 1.0)
    return cv2.normalize(noise, None, 20, 235, cv2.NORM_MINMAX)


def constructed_pair(background_m=25.0, box_m=8.0, box=(160, 240, 40, 160)):
    """A rectified pair of a textured wall ``background_m`` away and a textured box ``box_m`` away in front of it
    (left-image columns box[0]:box[1], rows box[2]:box[3]): left and right images (grey), and the true depth."""
    f_b = CAMERA.fx * BASELINE
    d_background, d_box = f_b / background_m, f_b / box_m
    wall, front = texture(1), texture(2)
    left, right = np.zeros((2, CAMERA.height, CAMERA.width), np.float32)
    truth = np.full((CAMERA.height, CAMERA.width), background_m, np.float32)
    u = np.arange(CAMERA.width, dtype=np.float32)
    for row in range(CAMERA.height):
        # each surface's texture is indexed by its left-image column; in the right image a point moves f b / z left
        left[row] = np.interp(u, np.arange(wall.shape[1]), wall[row])
        right[row] = np.interp(u + d_background, np.arange(wall.shape[1]), wall[row])
        if box[2] <= row < box[3]:
            inside = (u >= box[0]) & (u < box[1])
            left[row, inside] = np.interp(u[inside], np.arange(front.shape[1]), front[row])
            truth[row, inside] = box_m
            shown = (u + d_box >= box[0]) & (u + d_box < box[1])
            right[row, shown] = np.interp(u[shown] + d_box, np.arange(front.shape[1]), front[row])
    return left.astype(np.uint8), right.astype(np.uint8), truth, (d_background, d_box)


def test_a_plane_at_a_known_depth_warps_right_to_left_to_a_thousandth_of_a_pixel():
    import torch

    from gvdepth_core.training.warp import source_pixels

    depth = torch.full((1, 1, CAMERA.height, CAMERA.width), 12.5, dtype=torch.float64)
    cam = CAMERA.tensor(torch.float64)[None]
    motion = torch.from_numpy(right_from_left(BASELINE))[None]
    u_s, v_s, z_s = source_pixels(depth, cam, motion, cam)
    u = torch.arange(CAMERA.width, dtype=torch.float64)[None, None, None, :]
    v = torch.arange(CAMERA.height, dtype=torch.float64)[None, None, :, None]
    assert (u_s - (u - CAMERA.fx * BASELINE / 12.5)).abs().max() < 1e-3  # 20 px of disparity
    assert (v_s - v).abs().max() < 1e-3 and (z_s - 12.5).abs().max() < 1e-9


def test_sgm_depth_of_a_constructed_pair_is_metric_and_the_left_right_check_drops_the_occlusion():
    left, right, truth, (d_background, d_box) = constructed_pair()
    result = stereo_depth(left, right, CAMERA, BASELINE)
    inner = np.zeros_like(truth, bool)
    inner[50:150, 60:340] = True
    box = np.zeros_like(inner)
    box[50:150, 170:230] = True
    for region in (inner & ~box, box):
        kept = result.valid & region
        assert kept.sum() > 0.8 * region.sum()
        assert np.median(np.abs(result.depth[kept] - truth[kept]) / truth[kept]) < 0.02
    # left of the box, a band (d_box - d_background wide) of the wall is hidden behind the box in the right view
    band = np.zeros_like(inner)
    band[50:150, int(160 - (d_box - d_background)) + 2:158] = True
    assert (result.valid & band).sum() < 0.2 * band.sum()
    assert (result.confidence[~result.valid] == 0).all() and (result.confidence[result.valid] > 0).all()


def test_the_left_right_check_on_constructed_disparities():
    d_left = np.full((1, 10), 2.0, np.float32)
    d_right = np.full((1, 10), 2.0, np.float32)
    d_right[0, 5] = 6.0  # the right pixel that left pixel 7 lands on disagrees
    d_left[0, 1] = 3.0   # lands outside the right image
    kept = left_right_consistent(d_left, d_right, 1.0)
    assert kept[0].tolist() == [False, False, True, True, True, True, True, False, True, True]


def write_drive(root, right_suffix: str):
    """A one-frame KITTI raw drive in the raw layout, with the right image as PNG or JPEG."""
    drive = root / "2011_01_01" / "2011_01_01_drive_0001_sync"
    for sub in ("image_02/data", "image_03/data", "velodyne_points/data"):
        (drive / sub).mkdir(parents=True)
    left, right, _, _ = constructed_pair()
    cv2.imwrite(str(drive / "image_02" / "data" / "0000000000.png"), cv2.cvtColor(left, cv2.COLOR_GRAY2BGR))
    cv2.imwrite(str(drive / "image_03" / "data" / f"0000000000{right_suffix}"), cv2.cvtColor(right, cv2.COLOR_GRAY2BGR))
    np.array([[10.0, 0.0, -1.0, 0.5]], np.float32).tofile(drive / "velodyne_points" / "data" / "0000000000.bin")
    f, cx, cy = CAMERA.fx, CAMERA.cx, CAMERA.cy
    (drive.parent / "calib_cam_to_cam.txt").write_text(
        "calib_time: 01-Jan-2011 00:00:00\n"
        f"P_rect_02: {f} 0 {cx} {f * 0.06} 0 {f} {cy} 0 0 0 1 0\n"
        f"P_rect_03: {f} 0 {cx} {-f * (BASELINE - 0.06)} 0 {f} {cy} 0 0 0 1 0\n"
        "R_rect_00: 1 0 0 0 1 0 0 0 1\n")
    (drive.parent / "calib_velo_to_cam.txt").write_text("R: 0 -1 0 0 0 -1 1 0 0\nT: 0 0 0\n")
    return drive


@pytest.mark.parametrize("suffix", [".png", ".jpg"])
def test_the_kitti_raw_reader_reads_the_right_camera_as_png_and_as_jpeg(tmp_path, suffix):
    from gvdepth_core.data.kitti import KittiRaw

    drive = write_drive(tmp_path, suffix)
    dataset = KittiRaw(drive, right=True, ego_motion="none")
    assert dataset.calib.stereo_baseline_m == pytest.approx(BASELINE)
    sample = dataset[0]
    view = sample.right
    assert view.name == "right" and view.offset == 0 and view.image.shape == sample.image.shape
    np.testing.assert_allclose(view.source_from_target, right_from_left(BASELINE))
    _, right, _, _ = constructed_pair()
    assert np.abs(view.image[..., 0].astype(int) - right).mean() < (0.01 if suffix == ".png" else 3.0)
    assert KittiRaw(drive, ego_motion="none")[0].right is None  # only when asked for
    (drive / "image_03" / "data" / f"0000000000{suffix}").unlink()
    with pytest.raises(FileNotFoundError, match="no right image"):
        dataset[0]


def test_a_drive_without_a_right_camera_says_so(tmp_path):
    import shutil

    from gvdepth_core.data.kitti import KittiRaw

    drive = write_drive(tmp_path, ".png")
    shutil.rmtree(drive / "image_03")
    with pytest.raises(FileNotFoundError, match="no image_03"):
        KittiRaw(drive, right=True, ego_motion="none")


def test_sgm_depth_of_the_city_drive_agrees_with_its_lidar(kitti_city_drive):
    from gvdepth_core.data.kitti import KittiRaw

    drive = KittiRaw(kitti_city_drive, right=True, ego_motion="none")
    assert drive.calib.stereo_baseline_m == pytest.approx(0.54, abs=0.01)
    sample = drive[drive.names.index("0000000100")]
    result = stereo_depth(sample.image, sample.right.image, sample.camera, drive.calib.stereo_baseline_m)
    both = result.valid & sample.valid
    assert result.valid.mean() > 0.4 and both.sum() > 5000
    assert np.mean(np.abs(result.depth[both] - sample.depth[both]) / sample.depth[both]) < 0.1


def test_stereo_signals_add_the_right_view_and_fill_sgm_labels_where_the_lidar_is_empty(tmp_path):
    from gvdepth_core.training.data import build_dataset

    drive = write_drive(tmp_path, ".png")
    entry = {"format": "kitti-raw", "drive": str(drive), "ego_motion": "none"}
    views = build_dataset({**entry, "stereo": {"views": True}})[0]
    assert views.right is None and [s.name for s in views.sources] == ["right"]
    assert np.isfinite(views.depth).sum() <= 1  # the LiDAR's one point: no labels asked for
    labelled = build_dataset({**entry, "stereo": {"views": False, "labels": True}})[0]
    assert labelled.sources is None
    _, _, truth, _ = constructed_pair()
    filled = np.isfinite(labelled.depth)
    assert filled.mean() > 0.5
    assert np.median(np.abs(labelled.depth[filled] - truth[filled]) / truth[filled]) < 0.02
    surfaces = build_dataset({**entry, "stereo": {"surfaces": True}})[0]
    assert surfaces.sources is None and surfaces.pseudo_labels is None  # the surface is no label
    np.testing.assert_array_equal(surfaces.depth, views.depth)
    labels = np.isfinite(labelled.depth)  # the same LiDAR with SGM, and the gaps between closed
    np.testing.assert_array_equal(surfaces.surface_depth[labels], labelled.depth[labels])
    assert np.isfinite(surfaces.surface_depth).sum() >= labels.sum()
    with pytest.raises(ValueError, match="views, labels and surfaces"):
        build_dataset({**entry, "stereo": {"disparity": True}})


def test_stereo_labels_stay_out_of_the_sky_and_leave_its_no_return_label_as_the_lidar_gives_it(kitti_city_drive):
    from gvdepth_core.training.sky import blue_pixels
    from gvdepth_core.training.data import build_dataset, label_real_sky

    entry = {"format": "kitti-raw", "drive": str(kitti_city_drive), "frames": [100, 100], "ego_motion": "none"}
    lidar_only = build_dataset(entry)[0]
    labelled = build_dataset({**entry, "stereo": {"labels": True}})[0]
    added = np.isfinite(labelled.depth) & ~lidar_only.valid
    assert added.mean() > 0.2  # SGM labels where the LiDAR is empty
    np.testing.assert_array_equal(labelled.pseudo_labels, added)
    np.testing.assert_array_equal(labelled.measured_depth, lidar_only.depth)
    assert not (added & blue_pixels(labelled.image)).any()
    sky = label_real_sky(lidar_only).sky
    assert sky.sum() > 100  # the frame has a no-return sky to keep
    assert not (added & sky).any()
    np.testing.assert_array_equal(label_real_sky(labelled).sky, sky)


def test_the_stereo_check_scores_each_cue_where_the_lidar_is_empty_and_above_its_top_row(tmp_path):
    from types import SimpleNamespace

    from gvdepth_core.data.kitti import KittiRaw
    from gvdepth_core.training.stereo import StereoCheck

    sample = KittiRaw(write_drive(tmp_path, ".png"), right=True, ego_motion="none")[0]
    _, _, truth, _ = constructed_pair()
    lidar_row = int(np.nonzero(sample.valid)[0][0])
    pred = SimpleNamespace(depth=truth * 1.1, depth_focal=truth.copy(), depth_vertical=np.full_like(truth, np.nan))
    check = StereoCheck()
    check(sample, pred, sample.valid)
    check(type(sample)(**{**vars(sample), "right": None}), pred, sample.valid)  # counted, not scored
    result = check.summary()
    assert result["frames"] == 1 and result["frames_without_right_camera"] == 1
    above, no_lidar = result["above_lidar"], result["no_lidar"]
    assert 0 < above["pixels"] < no_lidar["pixels"] and no_lidar["pixels"] > 0.5 * truth.size
    # SGM is within 2% of the truth on the textured scene, so the cues' errors show through it
    assert above["fused"]["abs_rel"] == pytest.approx(0.1, abs=0.02) and above["focal"]["abs_rel"] < 0.02
    assert no_lidar["fused"]["abs_rel"] == pytest.approx(0.1, abs=0.02)
    assert above["vertical"]["answered"] == 0 and np.isnan(above["vertical"]["abs_rel"])
    pixels, _ = check.regions(sample)["above_lidar"]
    assert not pixels[lidar_row:].any()


def test_the_surface_between_scan_lines_is_filled_on_one_plane_and_left_open_across_an_edge():
    from gvdepth_core.training.stereo import filled_between

    camera = Camera(400.0, 400.0, 199.5, 20.0, 400, 200, 1.6, 0.0)
    rows = np.arange(camera.height, dtype=np.float64)[:, None]
    with np.errstate(divide="ignore"):
        ground = np.broadcast_to(camera.fy * camera.height_m / (rows - camera.cy), (camera.height, camera.width))
    truth = np.where(rows > camera.cy + 5, ground, np.nan).astype(np.float32)
    truth[:, 299:] = np.where(rows > camera.cy + 5, 6.0, np.nan)  # a wall 6 m ahead beside the road
    scan = np.full(truth.shape, np.nan, np.float32)
    scan[30::6] = truth[30::6]  # scan lines 6 rows apart, 5 empty rows between them
    scan[:, 1::3] = np.nan  # and two columns of three empty along each line
    filled = filled_between(scan, camera)
    road = np.isfinite(truth[:, 20:280]) & (rows >= 30) & (rows <= 30 + 6 * 28)
    np.testing.assert_allclose(filled[:, 20:280][road], truth[:, 20:280][road], rtol=1e-4)  # exact on a plane
    wall = np.s_[31:35, 305:395]
    np.testing.assert_allclose(filled[wall], 6.0)
    # the empty column between the road (297) and the wall (299): no gap of one surface, except where the road is
    # itself about 6 m away
    assert np.isnan(filled[40:170, 298]).mean() > 0.8
    far = filled_between(scan, camera, max_gap_px=(4, 3))  # lines 6 apart are more than a 4-pixel gap
    assert np.isnan(far[31:35, 20:280]).all()
