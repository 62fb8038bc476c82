"""A synthetic multi-camera driving world with exact dense depth, rendered for any camera.

Scenes are a flat road (lanes, kerb lines, sidewalks, verges) with axis-aligned boxes standing on it: cars,
vans, trucks, pedestrians, cyclists, poles, signs, tree trunks and crowns, and buildings along both sides.
Each pixel's ray is intersected analytically with the ground and every box (no rasterisation error), so the
depth map is exact; colour is rendered with 2x2 supersampling for anti-aliased edges. Each "city" scales
vehicle and building sizes differently, so that the object-size cue carries a domain bias, as the paper
argues. Everything is deterministic from (preset, seed, index).

Ego frame: x right, y forward, z up, ground at z = 0, camera at (0, 0, h) (see geometry.py).
"""
from __future__ import annotations

import hashlib
import logging
import math
import os
import zipfile
from dataclasses import astuple, dataclass
from pathlib import Path

import numpy as np

from ..geometry.formulas import Camera, transform_points
from .base import DepthDataset, Sample, lidar_sample


@dataclass(frozen=True)
class Preset:
    """A camera setup modelled on one of the paper's datasets (full-resolution intrinsics)."""

    name: str
    width: int
    height: int
    focal_px: float
    height_m: float
    pitch_deg: float
    city: str


PRESETS = {p.name: p for p in (
    Preset("kitti", 1242, 375, 721.0, 1.659, -0.664, "karlsruhe"),
    Preset("ddad", 1936, 1216, 2180.0, 1.459, -0.519, "ann_arbor"),
    Preset("waymo", 1920, 1280, 2060.0, 2.145, -0.331, "phoenix"),
    Preset("argoverse", 2464, 2056, 3894.0, 1.678, 0.021, "pittsburgh"),
    Preset("drivingstereo", 1762, 800, 2000.0, 1.739, -0.561, "beijing"),
)}

#: Per-city size multipliers for (vehicles, buildings), and road width in lanes.
CITIES = {"karlsruhe": (0.95, 0.9, 2), "ann_arbor": (1.08, 0.8, 3), "phoenix": (1.12, 0.7, 3),
          "pittsburgh": (1.0, 1.1, 2), "beijing": (0.98, 1.3, 3)}

# (kind, width, length, height) means in metres, before the city's scale; sizes vary ±12% per object
OBJECTS = (("car", 1.8, 4.4, 1.5), ("van", 2.0, 5.2, 2.1), ("truck", 2.5, 9.0, 3.4), ("pedestrian", 0.5, 0.4, 1.72),
           ("cyclist", 0.6, 1.7, 1.7), ("pole", 0.15, 0.15, 5.0), ("sign", 0.7, 0.1, 2.6))
LANE_WIDTH_M = 3.5
LIDAR_BEAMS = 64
#: LiDAR frame (REP-103 body axes: x forward, y left, z up) mounted 0.3 m behind and 0.08 m above the camera:
#: the 4x4 transform from LiDAR to camera optical coordinates.
LIDAR_TO_CAMERA = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, -0.08], [1.0, 0.0, 0.0, -0.3], [0.0, 0.0, 0.0, 1.0]])
LIDAR_ELEVATION_DEG = (-24.8, 2.0)  # HDL-64-like vertical field of view


@dataclass
class Box:
    lo: np.ndarray  # (x, y, z) min corner, ego frame
    hi: np.ndarray
    colour: np.ndarray  # RGB 0..1
    kind: str


def preset_camera(preset: Preset, width: int, pitch_rad: float | None = None, height_m: float | None = None) -> Camera:
    """The preset's camera at ``width`` pixels wide (intrinsics scaled exactly), at its height and pitch (or the
    ones given)."""
    full = Camera(preset.focal_px, preset.focal_px, preset.width / 2 - 0.5, preset.height / 2 - 0.5,
                  preset.width, preset.height, preset.height_m if height_m is None else height_m,
                  math.radians(preset.pitch_deg) if pitch_rad is None else pitch_rad)
    return full.resize(width, max(8, round(preset.height * width / preset.width)))


@dataclass(frozen=True)
class Ground:
    """Ground height along the road, ``z = slope·y + amplitude·sin(2π y / wavelength + phase)`` (the paper's
    "ground plane modulation"); all zero gives the flat plane of the geometry module."""

    slope: float = 0.0
    amplitude: float = 0.0
    wavelength: float = 30.0
    phase: float = 0.0

    @property
    def flat(self) -> bool:
        return self.slope == 0.0 and self.amplitude == 0.0

    def height(self, y: np.ndarray | float) -> np.ndarray | float:
        return self.slope * y + self.amplitude * np.sin(2 * np.pi * y / self.wavelength + self.phase)

    def dheight(self, y: np.ndarray) -> np.ndarray:
        return self.slope + self.amplitude * 2 * np.pi / self.wavelength * np.cos(2 * np.pi * y / self.wavelength + self.phase)


def sample_scene(rng: np.random.Generator, city: str, modulated: bool = False) -> tuple[list[Box], dict]:
    vehicle_scale, building_scale, lanes = CITIES[city]
    road_half = lanes * LANE_WIDTH_M / 2 + rng.uniform(-0.3, 0.3)
    style = {"road_half": road_half, "lanes": lanes, "sidewalk": rng.uniform(2.0, 4.0),
             "asphalt": rng.uniform(0.28, 0.42), "sun": np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.8, -0.2), 1.0]),
             "sky": np.array([rng.uniform(0.45, 0.65), rng.uniform(0.6, 0.8), rng.uniform(0.85, 1.0)])}
    style["sun"] /= np.linalg.norm(style["sun"])
    style["ground"] = Ground(rng.uniform(-0.02, 0.02), rng.uniform(0.0, 0.08), rng.uniform(15, 40),
                             rng.uniform(0, 2 * np.pi)) if modulated else Ground()
    boxes: list[Box] = []

    def add(kind, x, y, w, length, h, z0=0.0, colour=None):
        colour = rng.uniform(0.1, 0.9, 3) if colour is None else colour
        z0 = z0 + style["ground"].height(y)  # objects stand on the (modulated) ground at their centre
        boxes.append(Box(np.array([x - w / 2, y - length / 2, z0]), np.array([x + w / 2, y + length / 2, z0 + h]),
                         np.asarray(colour, float), kind))

    for _ in range(rng.integers(4, 14)):
        kind, w, length, h = OBJECTS[rng.choice(len(OBJECTS), p=[0.45, 0.1, 0.06, 0.16, 0.07, 0.1, 0.06])]
        jitter = rng.uniform(0.88, 1.12, 3)
        scale = vehicle_scale if kind in ("car", "van", "truck") else 1.0
        w, length, h = w * jitter[0] * scale, length * jitter[1] * scale, h * jitter[2] * scale
        if kind in ("car", "van", "truck"):
            lane = rng.integers(0, lanes)
            x = -road_half + (lane + 0.5) * (2 * road_half / lanes) + rng.uniform(-0.4, 0.4)
        elif kind in ("pole", "sign"):
            x = rng.choice([-1, 1]) * (road_half + rng.uniform(0.3, 1.0))
        else:
            x = rng.choice([-1, 1]) * (road_half + rng.uniform(0.2, style["sidewalk"])) if rng.random() < 0.7 \
                else rng.uniform(-road_half, road_half)
        y = rng.uniform(1.5, 60.0)  # some are near enough to be cut by the image's bottom edge
        if abs(x) < road_half + w / 2:
            # on the road: nothing overlaps the ego vehicle (its front is ~2 m ahead of the camera)
            y = max(y, length / 2 + 3.0)
        add(kind, x, y, w, length, h)
        if kind == "sign":  # a plate on top of its post
            add("sign", x, y, 0.8, 0.05, 0.6, z0=h, colour=rng.choice([[0.8, 0.1, 0.1], [0.1, 0.3, 0.8]]))
    for side in (-1, 1):  # trees on the verge and buildings behind
        for _ in range(rng.integers(1, 4)):
            x, y = side * (road_half + style["sidewalk"] + rng.uniform(0.5, 2.0)), rng.uniform(5, 70)
            trunk = rng.uniform(2.0, 3.5)
            add("tree", x, y, 0.35, 0.35, trunk, colour=[0.35, 0.25, 0.15])
            crown = rng.uniform(2.0, 4.0)
            add("tree", x, y, crown, crown, crown, z0=trunk, colour=[0.15, rng.uniform(0.35, 0.55), 0.15])
        y = rng.uniform(-5, 10)
        while y < 120:
            length = rng.uniform(8, 30) * building_scale
            setback = road_half + style["sidewalk"] + rng.uniform(3.0, 8.0)
            depth = rng.uniform(8, 15)
            add("building", side * (setback + depth / 2), y + length / 2, depth, length,
                rng.uniform(6, 25) * building_scale, colour=rng.uniform(0.35, 0.85, 3))
            y += length + rng.uniform(0.0, 6.0)
    return boxes, style


def _rotation(pitch: float) -> np.ndarray:
    s, c = math.sin(pitch), math.cos(pitch)
    return np.array([[1.0, 0.0, 0.0], [0.0, s, -c], [0.0, c, s]])  # ego -> camera, as in method.md


def _ground_hits(rays: np.ndarray, height_m: float, ground: Ground) -> np.ndarray:
    """Ray parameter (= camera depth) where each ray meets the ground; inf where it does not."""
    dz, dy = rays[..., 2], rays[..., 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        if ground.flat:
            return np.where(dz < -1e-9, -height_m / dz, np.inf)
        # the tilted plane first, then Newton steps on h + t·d_z - z_g(t·d_y) = 0
        denom = dz - ground.slope * dy
        t = np.where(denom < -1e-9, -height_m / denom, np.inf)
        ok = np.isfinite(t)
        for _ in range(8):
            f = height_m + t * dz - ground.height(t * dy)
            t = np.where(ok, t - f / (dz - ground.dheight(t * dy) * dy), t)
        f = height_m + t * dz - ground.height(t * dy)
        return np.where(ok & (t > 0) & (np.abs(f) < 1e-6), t, np.inf)


def cast(camera: Camera, boxes: list[Box], u: np.ndarray, v: np.ndarray, ground: Ground = Ground()):
    """Ray-cast pixel positions (u, v): depth (camera z, inf for sky), hit point (ego), face normal (ego), box id."""
    rays_cam = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)], -1)
    rays = rays_cam @ _rotation(camera.pitch_rad)  # R^T applied to each ray: ego directions, camera-z = 1
    origin = np.array([0.0, 0.0, camera.height_m])
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = _ground_hits(rays, camera.height_m, ground)
        hit_id = np.full(u.shape, -1, np.int32)
        normal = np.zeros(u.shape + (3,))
        normal[..., 2] = 1.0
        inv = 1.0 / rays
        R = _rotation(camera.pitch_rad)
        for i, box in enumerate(boxes):
            # only the rays inside the box's projected bounding rectangle can hit it
            corners = np.array([[x, y, z] for x in (box.lo[0], box.hi[0]) for y in (box.lo[1], box.hi[1])
                                for z in (box.lo[2], box.hi[2])])
            cam = (corners - origin) @ R.T
            if (cam[:, 2] > 0.05).all():
                cu = camera.fx * cam[:, 0] / cam[:, 2] + camera.cx
                cv = camera.fy * cam[:, 1] / cam[:, 2] + camera.cy
                sel = np.nonzero((u >= cu.min() - 1) & (u <= cu.max() + 1) & (v >= cv.min() - 1) & (v <= cv.max() + 1))
            elif (cam[:, 2] <= 0.05).all():
                continue  # behind the camera
            else:
                sel = np.nonzero(np.ones(u.shape, bool))
            if len(sel[0]) == 0:
                continue
            r, ir = rays[sel], inv[sel]
            t0 = (box.lo - origin) * ir
            t1 = (box.hi - origin) * ir
            near = np.minimum(t0, t1)
            t_enter = near.max(-1)
            t_exit = np.maximum(t0, t1).min(-1)
            hit = (t_enter <= t_exit) & (t_enter > 0) & (t_enter < depth[sel])
            if hit.any():
                idx = tuple(a[hit] for a in sel)
                depth[idx] = t_enter[hit]
                hit_id[idx] = i
                axis = near[hit].argmax(-1)
                n = np.zeros((len(axis), 3))
                n[np.arange(len(axis)), axis] = -np.sign(r[hit][np.arange(len(axis)), axis])
                normal[idx] = n
    points = origin + rays * depth[..., None]
    return depth, points, normal, hit_id


def shade(points, normal, hit_id, depth, boxes: list[Box], style: dict, v_norm: np.ndarray) -> np.ndarray:
    """RGB 0..1 for each ray: procedural textures from world coordinates, sun shading, sky gradient."""
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    colour = np.zeros(depth.shape + (3,))
    ground = (hit_id < 0) & np.isfinite(depth)
    with np.errstate(invalid="ignore"):
        noise = 0.5 + 0.5 * np.sin(x * 7.3 + np.sin(y * 3.1) * 2.0) * np.sin(y * 5.7 + np.cos(x * 2.3))
    road_half, lane_w = style["road_half"], 2 * style["road_half"] / style["lanes"]
    gx, gy = x[ground], y[ground]
    base = np.full(gx.shape, style["asphalt"])
    lane_pos = (gx + road_half) / lane_w
    dash = (np.abs(lane_pos - np.round(lane_pos)) * lane_w < 0.07) & ((gy % 6.0) < 3.0) & \
           (np.round(lane_pos) > 0) & (np.round(lane_pos) < style["lanes"])
    edge = np.abs(np.abs(gx) - (road_half - 0.25)) < 0.08
    kerb = (np.abs(gx) > road_half) & (np.abs(gx) < road_half + 0.2)
    sidewalk = (np.abs(gx) >= road_half + 0.2) & (np.abs(gx) < road_half + style["sidewalk"])
    verge = np.abs(gx) >= road_half + style["sidewalk"]
    ground_rgb = np.repeat(base[:, None], 3, 1) * (0.85 + 0.3 * noise[ground][:, None])
    ground_rgb[dash | edge] = 0.9
    ground_rgb[kerb] = [0.75, 0.75, 0.72]
    ground_rgb[sidewalk] = np.array([0.62, 0.6, 0.57]) * (0.9 + 0.2 * ((np.floor(gx[sidewalk] * 2) + np.floor(gy[sidewalk] * 2)) % 2))[:, None]
    ground_rgb[verge] = np.array([0.25, 0.45, 0.18]) * (0.8 + 0.4 * noise[ground][verge])[:, None]
    colour[ground] = ground_rgb
    objects = hit_id >= 0
    if objects.any():
        table = np.stack([b.colour for b in boxes])
        rgb = table[hit_id[objects]] * (0.85 + 0.3 * noise[objects][:, None])
        building = np.array([boxes[i].kind == "building" for i in hit_id[objects]])
        windows = building & ((np.floor(z[objects] / 1.5) % 2 == 1) & (np.floor((x[objects] + y[objects]) / 1.8) % 2 == 0))
        rgb[windows] = rgb[windows] * 0.35 + np.array([0.1, 0.15, 0.25])
        colour[objects] = rgb
    light = 0.55 + 0.45 * np.clip(normal @ style["sun"], 0, 1)
    colour *= light[..., None]
    sky = ~np.isfinite(depth)
    colour[sky] = style["sky"] * (0.75 + 0.35 * np.clip(1 - v_norm[sky], 0, 1))[:, None]
    fog = np.exp(-np.nan_to_num(depth, posinf=1e4) / 250.0)[..., None]
    return np.where(sky[..., None], colour, colour * fog + style["sky"] * (1 - fog))


def render(camera: Camera, boxes: list[Box], style: dict, supersample: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """(RGB uint8 H x W x 3, depth float32 H x W with NaN for sky)."""
    vv, uu = np.mgrid[0:camera.height, 0:camera.width].astype(np.float64)
    depth = cast(camera, boxes, uu, vv, style["ground"])[0]
    offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
    acc = np.zeros((camera.height, camera.width, 3))
    for dv in offsets:
        for du in offsets:
            d, points, normal, hit = cast(camera, boxes, uu + du, vv + dv, style["ground"])
            acc += shade(points, normal, hit, d, boxes, style, (vv + dv) / camera.height)
    rgb = np.clip(acc / supersample ** 2 * 255, 0, 255).astype(np.uint8)
    return rgb, np.where(np.isfinite(depth), depth, np.nan).astype(np.float32)


def lidar_rows_cols(camera: Camera, columns: int = 400) -> tuple[np.ndarray, np.ndarray]:
    """Pixel positions a 64-beam LiDAR would sample: beams at fixed elevations, ``columns`` per beam."""
    elevations = np.radians(np.linspace(*LIDAR_ELEVATION_DEG, LIDAR_BEAMS))
    # a beam at elevation e (about the level horizon) meets the image at this row
    rows = camera.cy - camera.fy * np.tan(elevations + camera.pitch_rad)
    rows = rows[(rows >= 0) & (rows <= camera.height - 1)]
    cols = np.linspace(0, camera.width - 1, columns)
    return np.meshgrid(cols, rows)


_log = logging.getLogger("gvdepth.synthetic")
#: the code a rendered frame depends on: a change to any of these renders every frame again
_RENDER_SOURCES = (Path(__file__), Path(__file__).parents[1] / "geometry" / "camera.py")


def render_key(*identity: object) -> str:
    """The disk-cache name of a frame rendered from ``identity`` (everything that draws its scene and camera), the
    renderer's code and numpy's version (its random streams and float formatting)."""
    digest = hashlib.blake2b(repr((identity, np.__version__)).encode(), digest_size=16)
    for source in _RENDER_SOURCES:
        digest.update(source.read_bytes())
    return digest.hexdigest()


def cached_render(key: str, render_frame, directory: Path | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``render_frame()`` (RGB, depth), kept in the cache (``cache_dir()/synthetic/KEY.npz``) and read back from it
    bit for bit: a kitti-sized frame renders in ~0.6 s and loads in ~2 ms, so a resumed run's 250 synthetic frames
    cost seconds, not minutes. A kept file that does not read is rendered again (with a log line); a cache that cannot
    be written is skipped (with a log line)."""
    from .. import cache_dir

    path = (directory or cache_dir() / "synthetic") / f"{key}.npz"
    if path.is_file():
        try:
            with np.load(path, allow_pickle=False) as kept:
                return kept["rgb"], kept["depth"]
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as err:  # truncated or foreign file
            _log.warning("kept synthetic frame %s does not read (%s); rendering it again", path, err)
    rgb, depth = render_frame()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_name(f"{key}.{os.getpid()}.partial.npz")
        np.savez(partial, rgb=rgb, depth=depth)
        partial.replace(path)  # atomic: a concurrent reader sees the whole file or none
    except OSError as err:
        _log.warning("cannot keep rendered synthetic frames in %s (%s)", path.parent, err)
    return rgb, depth


class SyntheticWorld(DepthDataset):
    """``count`` frames of one preset's camera, rendered ``width`` pixels wide (intrinsics scaled exactly).

    Each frame draws a new scene and a small pitch jitter (``pitch_jitter_deg``, the vehicle's body motion).
    ``lidar=True`` replaces the dense depth with a 64-beam LiDAR-like sampling (and keeps the scan).
    ``ground_modulation=True`` gives each scene a mild slope (±1.1°) and bumps (up to 8 cm), so that the ground
    is no longer the plane the vertical cue assumes. ``height_jitter_m`` mounts each frame's camera at a height
    drawn uniformly within that many metres of the preset's, so that the image row of the ground no longer tells
    the focal cue its depth, as it does with one height (the vertical cue is given the height; a probe for another
    vehicle's camera, a tie at 150 steps: docs/results/history/finish_probes.md).
    """

    format_name = "synthetic"
    labelled = False  # its scenes know their boxes, but its samples carry none

    def __init__(self, preset: str = "kitti", count: int = 100, width: int = 416, seed: int = 0,
                 pitch_jitter_deg: float = 0.3, lidar: bool = False, pitch_oscillation_deg: float = 0.0,
                 oscillation_period_s: float = 2.0, ground_modulation: bool = False, height_jitter_m: float = 0.0):
        if preset not in PRESETS:
            raise ValueError(f"unknown preset {preset!r}; presets: {', '.join(PRESETS)}")
        if not 0.0 <= height_jitter_m < PRESETS[preset].height_m - 0.2:
            raise ValueError(f"height_jitter_m must be >= 0 and keep the camera 0.2 m or more above the ground "
                             f"(preset {preset}: {PRESETS[preset].height_m} m), got {height_jitter_m}")
        self.height_jitter_m = float(height_jitter_m)
        self.preset, self.width, self.seed = PRESETS[preset], width, seed
        self.pitch_jitter_deg, self.lidar = pitch_jitter_deg, lidar
        self.pitch_oscillation_deg, self.oscillation_period_s = pitch_oscillation_deg, oscillation_period_s
        self.ground_modulation = ground_modulation
        self.names = [f"{preset}_{seed}_{i:05d}" for i in range(count)]

    def pitch_change(self, index: int) -> float:
        """The vehicle's pitch change from rest at frame ``index`` (rad, nose up positive = camera pitch sign):
        an oscillation as from braking and bumps, plus jitter. Frames are 0.1 s apart."""
        rng = np.random.default_rng([self.seed, index, 1])
        wave = self.pitch_oscillation_deg * math.sin(2 * math.pi * index * 0.1 / self.oscillation_period_s)
        return math.radians(wave + rng.normal(0.0, self.pitch_jitter_deg))

    def frame_pitch(self, index: int) -> float:
        return math.radians(self.preset.pitch_deg) + self.pitch_change(index)

    def frame_height(self, index: int) -> float:
        """The camera's mounting height at frame ``index`` (m): the preset's, jittered by ``height_jitter_m``
        (a stream of its own, so that a jitter leaves the scenes and pitches of the frames as they were)."""
        if self.height_jitter_m == 0.0:
            return self.preset.height_m
        rng = np.random.default_rng([self.seed, index, 2])
        return self.preset.height_m + rng.uniform(-self.height_jitter_m, self.height_jitter_m)

    def load(self, name: str) -> Sample:
        index = self.names.index(name)
        rng = np.random.default_rng([self.seed, index, 0])
        camera = preset_camera(self.preset, self.width, self.frame_pitch(index), self.frame_height(index))
        boxes, style = sample_scene(rng, self.preset.city, self.ground_modulation)
        key = render_key(astuple(self.preset), self.seed, index, self.ground_modulation, astuple(camera))
        rgb, depth = cached_render(key, lambda: render(camera, boxes, style))
        stamp = (index + 1) * 100_000_000
        if not self.lidar:
            return Sample(name, rgb, camera, depth, stamp, sky=~np.isfinite(depth))
        cols, rows = lidar_rows_cols(camera)
        d = cast(camera, boxes, cols.ravel(), rows.ravel(), style["ground"])[0]
        ok = np.isfinite(d) & (d < 120.0)
        u, v, d = cols.ravel()[ok], rows.ravel()[ok], d[ok]
        in_camera = np.stack([(u - camera.cx) / camera.fx * d, (v - camera.cy) / camera.fy * d, d], 1)
        scan = transform_points(np.linalg.inv(LIDAR_TO_CAMERA), in_camera)  # as the mounted LiDAR sees it
        return lidar_sample(name, rgb, camera, scan, LIDAR_TO_CAMERA, stamp,
                            {"camera": "camera_optical", "lidar": "velodyne"})
