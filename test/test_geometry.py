import math

import cv2
import numpy as np
import pytest
import torch

from gvdepth_core.geometry import formulas as g
from gvdepth_core.geometry.formulas import Camera, CameraError

DT = torch.float64


def random_camera(rng: np.random.Generator) -> Camera:
    width, height = int(rng.integers(300, 2000)), int(rng.integers(200, 1300))
    f = rng.uniform(0.5, 2.0) * width
    return Camera(f * rng.uniform(0.98, 1.02), f, width * rng.uniform(0.4, 0.6), height * rng.uniform(0.35, 0.6),
                  width, height, rng.uniform(0.3, 2.5), math.radians(rng.uniform(-5, 3)))


def rotation_ego_to_camera(pitch: float) -> np.ndarray:
    """method.md's R: ego (x right, y forward, z up) -> optical camera frame."""
    s, c = math.sin(pitch), math.cos(pitch)
    return np.array([[1, 0, 0], [0, s, -c], [0, c, s]])


def rows(camera: Camera) -> torch.Tensor:
    return g.pixel_grid(camera.height, camera.width, like=torch.zeros((), dtype=DT))[1]


# ---- Camera ------------------------------------------------------------------------------------------
def test_camera_from_K_and_kitti_P():
    K = [700.0, 0, 600, 0, 710, 180, 0, 0, 1]
    cam = Camera.from_K(K, 1242, 375, 1.6, -0.01)
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (700, 710, 600, 180)
    P = np.array([[707.0, 0, 604.0, 45.7], [0, 707.0, 180.5, -0.34], [0, 0, 1, 0.005]])
    cam = Camera.from_kitti_P(P, 1242, 375)
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (707.0, 707.0, 604.0, 180.5)


@pytest.mark.parametrize("kwargs, message", [
    (dict(fx=0.0), "focal length must be positive"),
    (dict(fy=float("nan")), "fy is not finite"),
    (dict(height_m=-1.0), "height above ground must be positive"),
    (dict(pitch_rad=float("nan")), "pitch_rad is not finite"),
    (dict(pitch_rad=1.0), "beyond ±45°"),
    (dict(width=0), "image size"),
])
def test_camera_rejects_bad_values(kwargs, message):
    base = dict(fx=700.0, fy=700.0, cx=600.0, cy=180.0, width=1242, height=375, height_m=1.65, pitch_rad=0.0)
    with pytest.raises(CameraError, match=message):
        Camera(**{**base, **kwargs})


def test_resize_intrinsics_match_resized_pixels():
    """A point's pixel in the resized image equals the resized projection (cv2 pixel-centre convention)."""
    cam = Camera(721.0, 721.0, 609.6, 172.9, 1242, 375, 1.65, 0.0)
    small = cam.resize(621, 188)
    image = np.zeros((375, 1242), np.float32)
    image[200, 900] = 1.0
    # a bright block of 2x2 pixels, its centre at (900.5, 200.5) in the original image
    image[200:202, 900:902] = 1.0
    resized = cv2.resize(image, (621, 188), interpolation=cv2.INTER_AREA)
    v, u = np.unravel_index(np.argmax(resized), resized.shape)
    point = np.array([[(900.5 - cam.cx) / cam.fx * 10, (200.5 - cam.cy) / cam.fy * 10, 10.0]])
    pu, pv, _ = g.project_points(point, small)
    assert abs(pu[0] - u) < 0.51 and abs(pv[0] - v) < 0.51
    assert small.fx == pytest.approx(721.0 * 621 / 1242)
    assert small.fy == pytest.approx(721.0 * 188 / 375)


# ---- canonical transforms: exact round trips -----------------------------------------------------------
def test_round_trips_are_exact_for_random_cameras_under_crop_and_resize():
    rng = np.random.default_rng(0)
    for _ in range(20):
        base = random_camera(rng)
        left, top = int(rng.integers(0, base.width // 3)), int(rng.integers(0, base.height // 3))
        cropped = base.crop(left, top, base.width - left - 10, base.height - top - 5)
        resized = cropped.resize(int(cropped.width * rng.uniform(0.3, 1.5)), int(cropped.height * rng.uniform(0.3, 1.5)))
        for cam in (base, cropped, resized):
            t = cam.tensor(DT)[None]
            v = rows(cam)
            depth = torch.from_numpy(rng.uniform(1.0, 80.0, (1, 1, cam.height, cam.width)))
            back_f = g.fct(g.fct_inverse(depth, t, 1000.0), t, 1000.0)
            back_y = g.vct(g.vct_inverse(depth, v, t), v, t)
            assert torch.allclose(back_f, depth, rtol=1e-5, atol=0)
            assert torch.allclose(back_y, depth, rtol=1e-5, atol=0)


def test_vertical_canonical_map_follows_crop_and_resize_exactly():
    """C_Y is a pixel row: cropping shifts it by the crop's top, resizing maps it like any pixel row."""
    rng = np.random.default_rng(1)
    cam = random_camera(rng)
    depth = torch.from_numpy(rng.uniform(2.0, 60.0, (1, 1, cam.height, cam.width)))
    cy_full = g.vct_inverse(depth, rows(cam), cam.tensor(DT)[None])
    crop = cam.crop(5, 40, cam.width - 5, cam.height - 40)
    cy_crop = g.vct_inverse(depth[..., 40:, 5:], rows(crop), crop.tensor(DT)[None])
    assert torch.allclose(cy_crop, cy_full[..., 40:, 5:] - 40, rtol=0, atol=1e-6)
    s = 0.5
    small = cam.resize(round(cam.width * s), round(cam.height * s))
    sy = small.height / cam.height
    v_small = (rows(cam) + 0.5) * sy - 0.5  # where the original rows land in the resized image
    cy_small = g.vct_inverse(depth, v_small, small.tensor(DT)[None])
    assert torch.allclose(cy_small, (cy_full + 0.5) * sy - 0.5, rtol=0, atol=1e-6)


# ---- VCT against independent geometry -----------------------------------------------------------------
def test_vct_of_ground_pixels_equals_ray_plane_intersection():
    rng = np.random.default_rng(2)
    for _ in range(10):
        cam = random_camera(rng)
        R = rotation_ego_to_camera(cam.pitch_rad)
        us = rng.uniform(0, cam.width, 200)
        vs = rng.uniform(cam.horizon_row + 5, cam.height + 200, 200)  # below the horizon, some virtual rows
        ray_cam = np.stack([(us - cam.cx) / cam.fx, (vs - cam.cy) / cam.fy, np.ones_like(us)], 1)
        ray_ego = ray_cam @ R  # R^T applied to each ray
        t = -cam.height_m / ray_ego[:, 2]  # camera centre at ego height h, plane z_ego = 0
        expected = t * ray_cam[:, 2]
        v = torch.from_numpy(vs).reshape(1, 1, 1, -1)
        got = g.vct(v, v, cam.tensor(DT)[None]).reshape(-1).numpy()
        ground = g.ground_depth(v, cam.tensor(DT)[None]).reshape(-1).numpy()
        np.testing.assert_allclose(got, expected, rtol=1e-9)
        np.testing.assert_allclose(ground, expected, rtol=1e-9)


def test_inverse_vct_is_the_row_where_a_vertical_line_meets_the_ground():
    """Synthetic scene: points above the ground in the ego frame; drop a vertical line to the ground."""
    rng = np.random.default_rng(3)
    for _ in range(10):
        cam = random_camera(rng)
        R = rotation_ego_to_camera(cam.pitch_rad)
        n = 300
        ego = np.stack([rng.uniform(-8, 8, n), rng.uniform(3, 70, n), rng.uniform(0, 3, n)], 1)
        centre = np.array([0, 0, cam.height_m])
        p_cam = (ego - centre) @ R.T
        foot = ego * np.array([1, 1, 0])
        foot_cam = (foot - centre) @ R.T
        _, v, z = g.project_points(p_cam, cam)
        _, v_foot, _ = g.project_points(foot_cam, cam)
        got = g.vct_inverse(torch.from_numpy(z).reshape(1, 1, 1, -1), torch.from_numpy(v).reshape(1, 1, 1, -1),
                            cam.tensor(DT)[None]).reshape(-1).numpy()
        np.testing.assert_allclose(got, v_foot, rtol=0, atol=1e-6)
        # and the geometry module's own vertical drop agrees
        dropped = g.project_to_ground(torch.from_numpy(p_cam.T[None]), cam.tensor(DT)[None])[0].numpy().T
        np.testing.assert_allclose(dropped, foot_cam, atol=1e-9)


# ---- bounds at and around the horizon --------------------------------------------------------------------
@pytest.mark.parametrize("pitch_deg", [-5.0, -0.664, 0.0, 2.0])
def test_bounded_vct_is_finite_and_positive_at_above_and_below_the_horizon(pitch_deg):
    cam = Camera(721.0, 721.0, 609.0, 172.0, 1242, 375, 1.65, math.radians(pitch_deg))
    t = cam.tensor(DT)[None]
    vh = cam.horizon_row
    v = torch.tensor([vh - 300, vh - 1, vh, vh + 1e-6, vh + 0.5, vh + 1, 374.0, 900.0], dtype=DT).reshape(1, 1, 1, -1)
    far_ratio, near_ratio = 80.0 / 1.65, 1.0 / 1.65
    v_far, v_near = g.vct_bounds(t, far_ratio, near_ratio)
    assert float(v_far) > vh, "the far bound must lie strictly below the horizon"
    assert float(v_near) > cam.height, "the near bound reaches into the virtual extension below the image"
    for logit in (-50.0, -5.0, 0.0, 5.0, 50.0):
        row = v_far + (v_near - v_far) * torch.sigmoid(torch.full_like(v, logit))
        depth = g.vct(row, v, t)
        assert torch.isfinite(depth).all() and (depth > 0).all(), (logit, depth)
    # ground depth at the bound rows is the bound depth
    assert float(g.ground_depth(v_far, t)) == pytest.approx(80.0 * cam.height_m / 1.65)
    assert float(g.ground_depth(v_near, t)) == pytest.approx(1.0 * cam.height_m / 1.65)
    ground = g.ground_depth(v, t).reshape(-1)
    assert torch.isinf(ground[:3]).all() and (ground[:3] > 0).all(), "at/above the horizon: +inf, never negative"
    assert torch.isfinite(ground[4:]).all() and (ground[4:] > 0).all()


def test_bounds_and_embedding_do_not_depend_on_camera_height():
    low = Camera(721.0, 721.0, 609.0, 172.0, 1242, 375, 0.5, -0.01).tensor(DT)[None]
    high = Camera(721.0, 721.0, 609.0, 172.0, 1242, 375, 2.5, -0.01).tensor(DT)[None]
    for a, b in zip(g.vct_bounds(low, 48.0, 0.6), g.vct_bounds(high, 48.0, 0.6)):
        assert torch.equal(a, b)
    assert torch.equal(g.ground_embedding(low, 12, 39, 32.0), g.ground_embedding(high, 12, 39, 32.0))


def test_backproject_then_project_returns_the_pixel():
    cam = Camera(500.0, 510.0, 160.0, 90.0, 320, 192, 1.2, -0.02)
    depth = torch.from_numpy(np.random.default_rng(4).uniform(1, 50, (1, 1, 192, 320)))
    pts = g.backproject(depth, cam.tensor(DT)[None])[0].reshape(3, -1).T.numpy()
    u, v, z = g.project_points(pts, cam)
    vv, uu = np.mgrid[0:192, 0:320]
    np.testing.assert_allclose(u, uu.reshape(-1), atol=1e-9)
    np.testing.assert_allclose(v, vv.reshape(-1), atol=1e-9)
    np.testing.assert_allclose(z, depth.reshape(-1).numpy())


# ---- real data -----------------------------------------------------------------------------------------
def test_vct_ground_depth_matches_kitti_lidar_ground_returns(kitti_object):
    from gvdepth_core.data.kitti import KittiCalib, read_velodyne

    medians = []
    for calib_path in sorted((kitti_object / "calib").glob("*.txt")):
        frame = calib_path.stem
        image = cv2.imread(str(kitti_object / "image_2" / f"{frame}.png"))
        calib = KittiCalib.read(calib_path)
        cam = calib.camera(image.shape[1], image.shape[0], height_m=1.65, pitch_rad=0.0)
        pts = g.transform_points(calib.velo_to_camera(), read_velodyne(kitti_object / "velodyne" / f"{frame}.bin"))
        u, v, z = g.project_points(pts, cam)
        inside = (z > 0) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
        ground = inside & (np.abs(pts[:, 1] - 1.65) < 0.15) & (z > 5) & (z < 20)
        assert ground.sum() > 100, f"{frame}: only {ground.sum()} ground returns"
        vct_depth = g.ground_depth(torch.from_numpy(v[ground]).reshape(1, 1, 1, -1), cam.tensor(DT)[None]).reshape(-1)
        rel = np.abs(vct_depth.numpy() - z[ground]) / z[ground]
        medians.append(np.median(rel))
    assert len(medians) == 12
    assert np.median(medians) < 0.05, medians
    assert max(medians) < 0.10, medians


def test_sparse_depth_matches_kitti_projection_through_P2_R0_Tr(kitti_object):
    """The core's projection equals KITTI's documented P2 · R0_rect · Tr_velo_to_cam, nearest return per pixel."""
    from gvdepth_core.data.kitti import KittiCalib, read_velodyne

    frame = "000003"
    image = cv2.imread(str(kitti_object / "image_2" / f"{frame}.png"))
    calib = KittiCalib.read(kitti_object / "calib" / f"{frame}.txt")
    cam = calib.camera(image.shape[1], image.shape[0])
    velo = read_velodyne(kitti_object / "velodyne" / f"{frame}.bin")
    got = g.sparse_depth(g.transform_points(calib.velo_to_camera(), velo), cam)

    homogeneous = np.c_[velo[:, :3], np.ones(len(velo))].T
    rect = np.eye(4)
    rect[:3, :3] = calib.R0_rect
    projected = calib.P2 @ rect @ np.vstack([calib.Tr_velo_to_cam, [0, 0, 0, 1]]) @ homogeneous
    depth = projected[2]
    front = depth > 1e-3
    u, v, depth = projected[0, front] / depth[front], projected[1, front] / depth[front], depth[front]
    expected = np.full(got.shape, np.inf)
    cols, rows = np.rint(u).astype(int), np.rint(v).astype(int)
    ok = (cols >= 0) & (cols < cam.width) & (rows >= 0) & (rows < cam.height)
    for r, c, d in zip(rows[ok], cols[ok], depth[ok]):
        expected[r, c] = min(expected[r, c], d)
    expected[np.isinf(expected)] = np.nan
    assert np.isfinite(got).sum() > 10000
    np.testing.assert_array_equal(np.isnan(got), np.isnan(expected))
    np.testing.assert_allclose(got[np.isfinite(got)], expected[np.isfinite(expected)], rtol=1e-5)


def test_rigid_transform_from_quaternion():
    quarter = g.rigid_transform([1.0, 2.0, 3.0], [0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4)])
    np.testing.assert_allclose(g.transform_points(quarter, np.array([[1.0, 0.0, 0.0]])), [[1.0, 3.0, 3.0]], atol=1e-12)
    with pytest.raises(ValueError, match="invalid rotation quaternion"):
        g.rigid_transform([0, 0, 0], [0, 0, 0, 0])


def test_bounded_ground_depth_is_the_ground_depth_inside_the_bounds():
    cam = Camera(721.0, 721.0, 609.0, 172.0, 1242, 375, 1.65, math.radians(-0.66))
    t = cam.tensor(DT)[None]
    v = torch.tensor([cam.horizon_row - 10, cam.horizon_row, 200.0, 374.0, 5000.0], dtype=DT).reshape(1, 1, 1, -1)
    got = g.bounded_ground_depth(v, t, near_ratio=1.0, far_ratio=40.0).reshape(-1)
    exact = g.ground_depth(v, t).reshape(-1)
    assert got[0] == got[1] == pytest.approx(40.0 * 1.65)
    assert got[2] == pytest.approx(float(exact[2])) and got[3] == pytest.approx(float(exact[3]))
    assert got[4] == pytest.approx(1.65)


def test_quaternion_from_matrix_inverts_rigid_transform():
    rng = np.random.default_rng(5)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        T = g.rigid_transform([0, 0, 0], q)
        back = g.quaternion_from_matrix(T[:3, :3])
        np.testing.assert_allclose(g.rigid_transform([0, 0, 0], back), T, atol=1e-9)


def test_ground_depth_map_is_the_ground_depth_of_each_row():
    cam = Camera(721.0, 721.0, 609.0, 172.0, 1242, 375, 1.65, math.radians(-0.66))
    t = cam.tensor(DT)[None]
    depth = g.ground_depth_map(t, 375, 1242)[0, 0]
    assert depth.shape == (375, 1242)
    assert torch.isinf(depth[0]).all(), "above the horizon"
    assert float(depth[374, 0]) == pytest.approx(float(g.ground_depth(torch.tensor([[[[374.0]]]], dtype=DT), t)))
    assert torch.equal(depth[300], depth[300, :1].expand(1242)), "constant along a row"


def test_camera_backproject_in_numpy_is_geometry_backproject():
    """The node's torch-free point cloud (Camera.backproject) and the batched tensor formula agree."""
    cam = Camera(721.5, 710.0, 609.6, 172.9, 62, 19, 1.65, -0.02)
    depth = np.random.default_rng(0).uniform(1, 80, (19, 62)).astype(np.float32)
    expected = g.backproject(torch.from_numpy(depth)[None, None], cam.tensor()[None])[0].numpy()
    got = cam.backproject(depth)
    assert got.dtype == np.float32 and got.shape == (3, 19, 62)
    np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-5)
    with pytest.raises(CameraError, match="62x19"):
        cam.backproject(depth[:, :-1])


@pytest.mark.parametrize("pitch_deg", [-3.0, 0.0, 2.5])
def test_the_cameras_numpy_ground_depth_and_ray_angle_equal_the_torch_formulas(pitch_deg):
    """Camera.ground_depth and Camera.angle_below_horizon serve the torch-free inference path (adapt's ground check,
    the layout prior); they are geometry's formulas."""
    import math

    from gvdepth_core.geometry import formulas as geometry
    camera = Camera(700.0, 710.0, 600.0, 180.0, 1242, 375, 1.6, math.radians(pitch_deg))
    rows = np.arange(375, dtype=np.float64)
    cam = camera.tensor(torch.float64)[None]
    torch_depth = geometry.ground_depth(torch.from_numpy(rows), cam).numpy().reshape(-1)
    numpy_depth = camera.ground_depth(rows)
    finite = np.isfinite(torch_depth) & (torch_depth > 0)
    np.testing.assert_allclose(numpy_depth[finite], torch_depth[finite], rtol=1e-9)  # 1500 km at the horizon
    assert np.isnan(numpy_depth[~finite]).all()
    torch_angle = geometry.angle_below_horizon(torch.from_numpy(rows), cam).numpy().reshape(-1)
    np.testing.assert_allclose(camera.angle_below_horizon(rows), torch_angle, atol=1e-12)
