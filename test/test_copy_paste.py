import math

import numpy as np
import pytest
import torch

from gvdepth_core.training.copy_paste import CopyPasteConfig, Placement, cut_objects, paste, paste_random, pasted_points, place
from gvdepth_core.data.base import ObjectBox, Sample
from gvdepth_core.geometry.formulas import Camera, ground_depth


def _ground(camera: Camera) -> np.ndarray:
    v = np.arange(camera.height, dtype=np.float64)[:, None]
    g = (v - camera.cy) / camera.fy * math.cos(camera.pitch_rad) - math.sin(camera.pitch_rad)
    with np.errstate(divide="ignore"):
        depth = np.where(g > 1e-3, camera.height_m / g, np.nan)
    return np.repeat(depth, camera.width, axis=1)


def _source():
    """A level camera 1.65 m up; a 1.5 m tall, 2 m wide board facing it 10 m ahead, standing on the ground; dense GT."""
    camera = Camera(700.0, 700.0, 400.0, 150.0, 800, 300, 1.65, 0.0)
    depth = _ground(camera)
    contact_v = camera.cy + camera.fy * 1.65 / 10.0  # 265.5
    top_v = camera.cy + camera.fy * (1.65 - 1.5) / 10.0  # 160.5
    left_u, right_u = camera.cx - 70.0, camera.cx + 70.0
    v, u = np.mgrid[0:300, 0:800]
    board = (v >= top_v) & (v <= contact_v) & (u >= left_u) & (u <= right_u)
    depth[board] = 10.0
    image = np.full((300, 800, 3), 100, np.uint8)
    image[board] = (200, 30, 30)
    sample = Sample("src", image, camera, depth.astype(np.float32),
                    boxes=[ObjectBox("Car", (left_u, top_v, right_u, contact_v), 10.0)])
    return sample, board


def _heights(u, v, d, camera: Camera) -> np.ndarray:
    y = (v - camera.cy) / camera.fy * d
    return -math.cos(camera.pitch_rad) * y + math.sin(camera.pitch_rad) * d + camera.height_m


def test_a_pasted_object_stands_on_the_target_ground_with_its_depth_scale_and_height_from_h_and_theta():
    source, board = _source()
    [crop] = cut_objects(source)
    assert crop.contact_depth_m == 10.0 and crop.mask.mean() > 0.95  # the board (and its base) fills its box
    target_camera = Camera(500.0, 500.0, 320.0, 200.0, 640, 400, 2.2, 0.0)
    target = Sample("dst", np.zeros((400, 640, 3), np.uint8), target_camera, _ground(target_camera).astype(np.float32))
    placement = place(crop, target, 20.0, 300.0)
    # the contact row's ground depth is the contact depth, and the scale keeps the metric size
    contact = ground_depth(torch.tensor([placement.contact_v], dtype=torch.float64), target_camera.tensor(torch.float64)[None])
    assert float(contact.reshape(-1)[0]) == pytest.approx(20.0, rel=1e-4)
    assert placement.scale == pytest.approx(500.0 / 700.0 * 10.0 / 20.0, rel=1e-12)
    u, v, d = pasted_points(crop, placement)
    # the crop's returns where they were in the source: the identity placement at the source's own contact point
    x0, _, x1, contact_v = source.boxes[0].box
    su, sv, sd = pasted_points(crop, Placement(10.0, (x0 + x1) / 2, contact_v, 1.0))
    src_h = _heights(su, sv, sd, source.camera)
    assert src_h.min() == pytest.approx(0.0, abs=0.01) and src_h.max() == pytest.approx(1.5, abs=0.01)
    assert np.allclose(d, sd + 10.0)  # every return moved by d1 - d0
    # each return at the contact depth (the board) stands exactly as high above the target's ground as it stood
    # above the source's; the ground returns at its base, a few cm nearer, within 1 cm
    at_contact = sd == 10.0
    assert at_contact.mean() > 0.8
    assert np.allclose(_heights(u, v, d, target_camera)[at_contact], src_h[at_contact], atol=1e-4)
    assert np.allclose(_heights(u, v, d, target_camera), src_h, atol=0.01)
    pasted = paste(target, crop, placement)
    assert pasted is not None
    on = np.isfinite(pasted.depth) & (np.abs(pasted.depth - 20.0) < 1e-4) & (pasted.image[..., 0] > 150)
    rows, cols = np.nonzero(on)
    # 1.5 m x 2 m at 20 m with f 500: 37.5 x 50 pixels, its bottom on the contact row, centred on column 300
    assert rows.max() == pytest.approx(placement.contact_v, abs=1.0)
    assert rows.max() - rows.min() == pytest.approx(37.5, abs=1.5)
    assert cols.max() - cols.min() == pytest.approx(50.0, abs=1.5) and (cols.max() + cols.min()) / 2 == pytest.approx(300, abs=1)


def test_a_pitched_target_keeps_the_contact_exact_and_heights_close():
    source, board = _source()
    [crop] = cut_objects(source)
    pitched = Camera(500.0, 500.0, 320.0, 200.0, 640, 400, 1.5, math.radians(-1.5))
    target = Sample("dst", np.zeros((400, 640, 3), np.uint8), pitched, _ground(pitched).astype(np.float32))
    placement = place(crop, target, 15.0, 320.0)
    contact = ground_depth(torch.tensor([placement.contact_v], dtype=torch.float64), pitched.tensor(torch.float64)[None])
    assert float(contact.reshape(-1)[0]) == pytest.approx(15.0, rel=1e-4)
    u, v, d = pasted_points(crop, placement)
    heights = _heights(u, v, d, pitched)
    assert heights.min() == pytest.approx(0.0, abs=0.03) and heights.max() == pytest.approx(1.5, abs=0.05)


def test_a_paste_behind_a_nearer_surface_or_off_the_image_is_refused():
    source, _ = _source()
    [crop] = cut_objects(source)
    camera = Camera(500.0, 500.0, 320.0, 200.0, 640, 400, 2.2, 0.0)
    wall = np.full((400, 640), 5.0, np.float32)  # a wall 5 m ahead covers the whole view
    target = Sample("dst", np.zeros((400, 640, 3), np.uint8), camera, wall)
    assert paste(target, crop, place(crop, target, 20.0, 300.0)) is None
    open_road = Sample("dst", np.zeros((400, 640, 3), np.uint8), camera, _ground(camera).astype(np.float32))
    assert paste(open_road, crop, place(crop, open_road, 20.0, 5.0)) is None  # half off the left edge
    assert paste(open_road, crop, place(crop, open_road, 3.0, 300.0)) is None  # so near its base is below the image


def test_a_truncated_paste_is_allowed_up_to_max_truncated_and_keeps_its_geometry():
    source, _ = _source()
    [crop] = cut_objects(source)
    camera = Camera(500.0, 500.0, 320.0, 200.0, 640, 400, 2.2, 0.0)
    road = Sample("dst", np.zeros((400, 640, 3), np.uint8), camera, _ground(camera).astype(np.float32))
    # 4 m ahead: contact row 200 + 500 * 2.2 / 4 = 475, below the 400-row image; 1.5 m tall = 187.5 rows, so 60%
    # of the board is in view
    placement = place(crop, road, 4.0, 320.0)
    assert placement.contact_v == pytest.approx(475.0, abs=1e-6)
    assert paste(road, crop, placement) is None
    assert paste(road, crop, placement, max_truncated=0.35) is None
    pasted = paste(road, crop, placement, max_truncated=0.45)
    assert pasted is not None
    on = np.isfinite(pasted.depth) & (np.abs(pasted.depth - 4.0) < 1e-4) & (pasted.image[..., 0] > 150)
    rows, cols = np.nonzero(on)
    # the board's top row 475 - 187.5 = 287.5; it runs to the image's last row; 2 m wide at 4 m = 250 columns
    assert rows.min() == pytest.approx(287.5, abs=1.5) and rows.max() == 399
    assert cols.max() - cols.min() == pytest.approx(250.0, abs=2.5)
    # every return in view is the source's moved by d1 - d0 and stands as high above this ground as it stood there
    u, v, d = pasted_points(crop, placement)
    ui, vi = np.round(u).astype(int), np.round(v).astype(int)
    inside = (vi >= 0) & (vi < 400) & (ui >= 0) & (ui < 640)
    assert inside.any() and not inside.all()
    at_contact = inside & (np.abs(d - 4.0) < 1e-9)
    assert np.allclose(pasted.depth[vi[at_contact], ui[at_contact]], 4.0, atol=1e-5)
    x0, _, x1, contact_v = source.boxes[0].box
    su, sv, sd = pasted_points(crop, Placement(10.0, (x0 + x1) / 2, contact_v, 1.0))
    assert np.allclose(_heights(u, v, d, camera)[at_contact], _heights(su, sv, sd, source.camera)[at_contact], atol=1e-4)
    # half off the left edge: in view on a 0.6 allowance only
    assert paste(road, crop, place(crop, road, 20.0, 5.0), max_truncated=0.6) is not None
    with pytest.raises(ValueError, match="max_truncated"):
        CopyPasteConfig(max_truncated=1.0)


def test_random_pastes_follow_the_config_and_frames_without_labels_give_no_crops():
    source, _ = _source()
    bank = cut_objects(source)
    camera = Camera(500.0, 500.0, 320.0, 200.0, 640, 400, 2.2, 0.0)
    target = Sample("dst", np.zeros((400, 640, 3), np.uint8), camera, _ground(camera).astype(np.float32))
    rng = np.random.default_rng(0)
    assert paste_random(target, bank, CopyPasteConfig(probability=0.0), rng) is target
    out = paste_random(target, bank, CopyPasteConfig(probability=1.0, max_objects=2), rng)
    assert out is not target and (out.image[..., 0] > 150).any()
    assert cut_objects(Sample("none", source.image, source.camera, source.depth)) == []
    with pytest.raises(ValueError, match="probability"):
        CopyPasteConfig(probability=1.5)
    with pytest.raises(ValueError, match="depth_range_m"):
        CopyPasteConfig(depth_range_m=(10.0, 5.0))


def test_kitti_labels_are_read_and_give_crops(kitti_object):
    from gvdepth_core.data.kitti import KittiObject

    sample = KittiObject(kitti_object)[3]
    assert sample.boxes and sample.boxes[0].kind == "Car" and sample.boxes[0].depth_m == pytest.approx(13.22)
    crops = cut_objects(sample)
    assert crops and all(c.points_depth.size >= 30 for c in crops)
