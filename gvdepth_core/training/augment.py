"""Training augmentation: random crop and resize with exact intrinsics, so that one camera setup looks like many
(method.md, Training); exact pitch and roll changes of a real frame by rotation homographies (another mounting of
the same camera, no depth needed); height changes by re-rendering a frame from its measured and stereo-matched
surfaces, with what the new mounting sees and the old one did not masked; left-right flips that mirror c_x;
photometric changes that leave the geometry alone."""
from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np
import torch

from ..data.base import Sample
from ..geometry.formulas import Camera, project_points


@dataclass
class View:
    """A crop of ``[top:top+crop_h, left:left+crop_w]`` resized to the view's size."""

    image: np.ndarray  # float32 RGB in [0, 1], H x W x 3
    depth: np.ndarray  # float32, NaN where there is no GT
    sky: np.ndarray | None  # bool, where the sample knows there is no surface
    camera: Camera
    left: int
    top: int
    scale_x: float
    scale_y: float

    def to_view(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Original pixel coordinates -> this view's (the cv2 pixel-edge convention Camera.resize uses)."""
        return (u - self.left + 0.5) * self.scale_x - 0.5, (v - self.top + 0.5) * self.scale_y - 0.5

    def to_original(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return (u + 0.5) / self.scale_x - 0.5 + self.left, (v + 0.5) / self.scale_y - 0.5 + self.top


def random_view(sample: Sample, size: tuple[int, int], crop_range: tuple[float, float],
                rng: np.random.Generator) -> View:
    """A random crop (a fraction of the image's height in ``crop_range``, the output's aspect ratio, narrower
    where the image is) resized to ``size`` (height, width). Depth and sky are resized with nearest neighbours,
    so sparse GT stays sparse and exact."""
    out_h, out_w = size
    H, W = sample.image.shape[:2]
    fraction = rng.uniform(*crop_range)
    # an image narrower than the output's aspect gets a lower crop, so pixels stay square
    crop_h = max(2, min(H, round(H * fraction), round(W * out_h / out_w)))
    crop_w = max(2, min(W, round(crop_h * out_w / out_h)))
    top, left = int(rng.integers(0, H - crop_h + 1)), int(rng.integers(0, W - crop_w + 1))
    image = sample.image[top:top + crop_h, left:left + crop_w]
    depth = sample.depth[top:top + crop_h, left:left + crop_w]
    camera = sample.camera.crop(left, top, crop_w, crop_h).resize(out_w, out_h)
    rgb = cv2.resize(image, (out_w, out_h), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
    gt = cv2.resize(depth, (out_w, out_h), interpolation=cv2.INTER_NEAREST)
    sky = None
    if sample.sky is not None:
        sky = cv2.resize(sample.sky[top:top + crop_h, left:left + crop_w].astype(np.uint8), (out_w, out_h),
                         interpolation=cv2.INTER_NEAREST).astype(bool)
    return View(rgb, gt, sky, camera, left, top, out_w / crop_w, out_h / crop_h)


def view_of(view: View, array: np.ndarray) -> np.ndarray:
    """An H x W map of the view's sample (a mask, say) cropped and resized as the view was (nearest neighbours)."""
    out_h, out_w = view.image.shape[:2]
    crop_w, crop_h = round(out_w / view.scale_x), round(out_h / view.scale_y)
    crop = array[view.top:view.top + crop_h, view.left:view.left + crop_w]
    dtype = array.dtype
    resized = cv2.resize(crop.astype(np.uint8) if dtype == bool else crop, (out_w, out_h), interpolation=cv2.INTER_NEAREST)
    return resized.astype(dtype)


#: mirrors x in an optical frame: a motion seen in flipped images is ``FLIP_X · T · FLIP_X``
FLIP_X = np.diag([-1.0, 1.0, 1.0, 1.0])


def mirrored(sample: Sample) -> Sample:
    """The sample flipped left-right, with c_x mirrored exactly, its video sources too (their motion mirrored);
    LiDAR scans are dropped: they would need the flip too, and training does not use them."""
    from ..data.base import SourceFrame

    flip = (lambda a: None if a is None else np.ascontiguousarray(a[:, ::-1]))
    sources = None if sample.sources is None else [
        SourceFrame(flip(s.image), s.camera.mirrored(), FLIP_X @ s.source_from_target @ FLIP_X, s.offset, s.name)
        for s in sample.sources]
    right = None if sample.right is None else SourceFrame(  # the mirrored right camera: a view at -b, as FLIP_X says
        flip(sample.right.image), sample.right.camera.mirrored(), FLIP_X @ sample.right.source_from_target @ FLIP_X,
        0, sample.right.name)
    return replace(sample, image=flip(sample.image), depth=flip(sample.depth), sky=flip(sample.sky),
                   pseudo_labels=flip(sample.pseudo_labels), surface_depth=flip(sample.surface_depth),
                   synthesised=flip(sample.synthesised),
                   camera=sample.camera.mirrored(), lidar=None, lidar_to_camera=None, sources=sources, right=right)


def _reprojected(depth: np.ndarray, camera: Camera, move, footprint: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """The points of a depth map moved by ``move`` (N x 3 optical-frame points -> the new camera's) and seen with
    the same intrinsics: the new depth map (the nearest point wins a pixel, NaN where none lands) and, per pixel,
    the flat index of the original pixel whose point it shows (-1 where none). ``footprint`` 2 lands each point on
    the 2 x 2 pixels around it, so that a surface the new view stretches (up to 2x) leaves no cracks."""
    height, width = depth.shape
    v, u = np.nonzero(np.isfinite(depth) & (depth > 0))
    points = move(camera.backproject(depth.astype(np.float64))[:, v, u].T)
    ahead = points[:, 2] > 1e-3
    points, origin = points[ahead], (v * width + u)[ahead]
    x, y, _ = project_points(points, camera)
    if footprint == 1:
        corners = [(np.rint(x), np.rint(y))]
    else:
        corners = [(np.floor(x) + dx, np.floor(y) + dy) for dx in (0, 1) for dy in (0, 1)]
    cols, rows = (np.concatenate(c).astype(np.int64) for c in zip(*corners))
    z, origin = np.tile(points[:, 2], len(corners)), np.tile(origin, len(corners))
    inside = (cols >= 0) & (cols < width) & (rows >= 0) & (rows < height)
    order = np.argsort(-z[inside], kind="stable")  # far first, so that the nearest point of a pixel is written last
    out = np.full(depth.shape, np.nan, np.float32)
    source = np.full(depth.shape, -1, np.int64)
    rows, cols = rows[inside][order], cols[inside][order]
    out[rows, cols] = z[inside][order]
    source[rows, cols] = origin[inside][order]
    return out, source


def camera_rotation(pitch_change_rad: float, roll_rad: float = 0.0) -> np.ndarray:
    """3x3: old optical-frame points to the optical frame of the same camera pitched up by ``pitch_change_rad`` (the
    sign of camera_pitch: the ground normal ``[0, -cos θ, sin θ]`` becomes that of θ + change) and then rolled by
    ``roll_rad`` about its optical axis (REP-103, positive lifts the camera's left side)."""
    from ..geometry.transforms import axis_rotation

    # points turn against the camera: its pitch up is -δ about x, its roll -φ about the optical axis (z)
    return axis_rotation("z", -roll_rad) @ axis_rotation("x", -pitch_change_rad)


def rotated_view(sample: Sample, pitch_change_rad: float, roll_rad: float = 0.0) -> Sample:
    """``sample`` as the same camera, rotated (:func:`camera_rotation`), would have seen it: the image warped by the
    homography ``K R K⁻¹`` (exact for any depth: a rotation has no parallax), each GT point moved to the pixel the
    rotated camera sees it at with its depth in that camera (nearest wins), the sky mask warped along, and the
    camera's pitch changed (a roll has no place in the camera's h/θ: the ground then tilts across the image, as it
    does on a camera mounted a little crooked). Pixels the original image did not cover are black, without depth, and
    ``synthesised``. Pseudo-label flags move with their points; the surface depth is dropped (re-render before turning).
    Video sources and the right camera keep their images; their motion from the target is turned with it."""
    R = camera_rotation(pitch_change_rad, roll_rad)
    camera = sample.camera
    K = camera.K
    H = K @ R @ np.linalg.inv(K)
    size = (camera.width, camera.height)
    image = cv2.warpPerspective(sample.image, H, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    depth, source = _reprojected(sample.depth, camera, lambda points: points @ R.T)
    pseudo = None if sample.pseudo_labels is None else \
        (source >= 0) & sample.pseudo_labels.reshape(-1)[np.maximum(source, 0)]
    sky = None if sample.sky is None else cv2.warpPerspective(sample.sky.astype(np.uint8), H, size,
                                                              flags=cv2.INTER_NEAREST).astype(bool)
    recorded = np.ones(sample.image.shape[:2], np.uint8) if sample.synthesised is None else \
        (~sample.synthesised).astype(np.uint8)
    synthesised = cv2.warpPerspective(recorded, H, size, flags=cv2.INTER_NEAREST) == 0
    unturn = np.eye(4)
    unturn[:3, :3] = R.T  # rotated-camera points back to the original camera's

    def turned(view):
        return None if view is None else replace(view, source_from_target=view.source_from_target @ unturn)
    return replace(sample, image=image, depth=depth, sky=sky, pseudo_labels=pseudo, surface_depth=None,
                   synthesised=synthesised,
                   camera=camera.with_pose(pitch_rad=camera.pitch_rad + pitch_change_rad), lidar=None,
                   lidar_to_camera=None, sources=None if sample.sources is None else [turned(s) for s in sample.sources],
                   right=turned(sample.right))


#: a re-rendered pixel is kept where the old view's surface, at the pixel its point came from, is within this share
#: of the point's depth: elsewhere the new mounting sees something the old one did not (behind an obstacle)
SURFACE_AGREEMENT = 0.08


def raised_view(sample: Sample, height_change_m: float) -> Sample:
    """``sample`` as the same camera mounted ``height_change_m`` higher (negative: lower) along the ground's normal
    would have seen it, re-rendered from ``sample.surface_depth`` (LiDAR with stereo): each pixel of the new view
    takes the colour of the old pixel its surface point came from (the surface splatted into the new view, nearest
    first, then looked up back in the old view); where the new view sees what the old one did not (the ground
    behind an obstacle, below the old image's bottom edge when lowered, surfaces neither LiDAR nor stereo measured)
    the pixel has no depth nor sky label, its colour is filled in from around it and it is ``synthesised`` (no
    photometric target). The sky (infinitely far) does not move. The GT points are moved along and kept where the
    new view sees them; the motion to the video sources and the right camera starts from the new mounting."""
    if sample.surface_depth is None:
        raise ValueError(f"{sample.name}: re-rendering at another height needs the frame's surface depth "
                         "(stereo: {surfaces: true} on a reader with a right camera)")
    camera = sample.camera
    new_height = camera.height_m + float(height_change_m)
    if new_height < 0.2:
        raise ValueError(f"a camera {camera.height_m:.2f} m high lowered by {-height_change_m:.2f} m is under the "
                         "ground's 0.2 m")
    # the ground plane is n·p + h = 0 (geometry.py): a point's height above it stays, so p' = p - Δh n
    normal = np.array([0.0, -np.cos(camera.pitch_rad), np.sin(camera.pitch_rad)])
    shift = -float(height_change_m) * normal
    surface, _ = _reprojected(sample.surface_depth, camera, lambda points: points + shift, footprint=2)
    height, width = surface.shape
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    old = camera.backproject(surface.astype(np.float64)).reshape(3, -1).T - shift  # each pixel's point, old camera
    map_u, map_v, old_z = (a.reshape(height, width) for a in project_points(old, camera))
    seen = np.isfinite(surface) & np.isfinite(map_u) & np.isfinite(map_v)
    seen &= (map_u > -0.5) & (map_u < width - 0.5) & (map_v > -0.5) & (map_v < height - 0.5)
    cols = np.clip(np.rint(np.nan_to_num(map_u)), 0, width - 1).astype(np.int64)
    rows = np.clip(np.rint(np.nan_to_num(map_v)), 0, height - 1).astype(np.int64)
    there = sample.surface_depth[rows, cols]
    with np.errstate(invalid="ignore"):
        seen &= np.abs(there - old_z) <= SURFACE_AGREEMENT * old_z
    sky = None if sample.sky is None else sample.sky & ~seen  # infinitely far: the same pixel
    unseen = ~seen if sky is None else ~(seen | sky)
    map_u, map_v = np.where(seen, map_u, u).astype(np.float32), np.where(seen, map_v, v).astype(np.float32)
    image = cv2.remap(sample.image, map_u, map_v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    if unseen.any():
        image = cv2.inpaint(np.ascontiguousarray(image), unseen.astype(np.uint8), 3, cv2.INPAINT_TELEA)
    depth, source = _reprojected(sample.depth, camera, lambda points: points + shift)
    with np.errstate(invalid="ignore"):
        visible = seen & (np.abs(depth - surface) <= SURFACE_AGREEMENT * surface)
    depth = np.where(visible, depth, np.nan).astype(np.float32)
    pseudo = None if sample.pseudo_labels is None else \
        visible & sample.pseudo_labels.reshape(-1)[np.maximum(source, 0)]
    synthesised = unseen if sample.synthesised is None else unseen | (seen & sample.synthesised[rows, cols])
    back = np.eye(4)
    back[:3, 3] = -shift  # new-camera points back to the old camera's

    def moved(view):
        return None if view is None else replace(view, source_from_target=view.source_from_target @ back)
    return replace(sample, image=image, depth=depth, sky=sky, pseudo_labels=pseudo,
                   surface_depth=np.where(seen, surface, np.nan).astype(np.float32), synthesised=synthesised,
                   camera=camera.with_pose(height_m=new_height), lidar=None, lidar_to_camera=None, boxes=None,
                   sources=None if sample.sources is None else [moved(s) for s in sample.sources],
                   right=moved(sample.right))


def source_at_view_scale(source, view: View) -> tuple[np.ndarray, Camera]:
    """A video source's whole image resized by the view's scale (not cropped: a target pixel may come from outside
    the view's crop), float32 RGB in [0, 1], and its camera."""
    H, W = source.image.shape[:2]
    width, height = max(2, round(W * view.scale_x)), max(2, round(H * view.scale_y))
    image = cv2.resize(source.image, (width, height), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
    return image, source.camera.resize(width, height)


@dataclass
class PhotometricConfig:
    """Photometric augmentation, applied to each view on its own (the consistency loss then asks for the same
    depth under both). Ranges are ± around no change; probabilities per view."""

    probability: float = 0.8
    brightness: float = 0.25
    contrast: float = 0.25
    saturation: float = 0.3
    gamma: float = 0.25
    blur_probability: float = 0.2
    blur_sigma_px: float = 1.2
    noise_std: float = 0.02
    jpeg_probability: float = 0.3
    jpeg_quality: tuple[int, int] = (30, 90)

    def __post_init__(self) -> None:
        for name in ("probability", "blur_probability", "jpeg_probability"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"photometric {name} must be in [0, 1], got {getattr(self, name)}")
        for name in ("brightness", "contrast", "saturation", "gamma"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"photometric {name} must be in [0, 1), got {getattr(self, name)}")
        lo, hi = (int(q) for q in self.jpeg_quality)
        if not 1 <= lo <= hi <= 100:
            raise ValueError(f"photometric jpeg_quality must be 1 <= lo <= hi <= 100, got {self.jpeg_quality}")
        self.jpeg_quality = (lo, hi)


def photometric(rgb: np.ndarray, cfg: PhotometricConfig, rng: np.random.Generator) -> np.ndarray:
    """float32 RGB in [0, 1] -> the same image with random brightness, contrast, saturation, gamma, blur, noise
    and JPEG artefacts (each drawn on its own), clipped to [0, 1]."""
    if rng.random() >= cfg.probability:
        return rgb
    out = rgb * rng.uniform(1 - cfg.brightness, 1 + cfg.brightness)
    mean = out.mean()
    out = (out - mean) * rng.uniform(1 - cfg.contrast, 1 + cfg.contrast) + mean
    grey = out.mean(axis=2, keepdims=True)
    out = (out - grey) * rng.uniform(1 - cfg.saturation, 1 + cfg.saturation) + grey
    out = np.clip(out, 0.0, 1.0) ** rng.uniform(1 - cfg.gamma, 1 + cfg.gamma)
    if rng.random() < cfg.blur_probability:
        out = cv2.GaussianBlur(out, (0, 0), rng.uniform(0.3, cfg.blur_sigma_px))
    if cfg.noise_std > 0:
        out = out + rng.normal(0.0, rng.uniform(0, cfg.noise_std), out.shape)
    out = np.clip(out, 0.0, 1.0).astype(np.float32)
    if rng.random() < cfg.jpeg_probability:
        quality = int(rng.integers(cfg.jpeg_quality[0], cfg.jpeg_quality[1] + 1))
        ok, data = cv2.imencode(".jpg", (out * 255 + 0.5).astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, quality])
        if ok:
            out = cv2.imdecode(data, cv2.IMREAD_UNCHANGED).astype(np.float32) / 255.0
    return out


def consistency_grid(view_1: View, view_2: View) -> tuple[torch.Tensor, torch.Tensor]:
    """For each pixel of view 2, its position in view 1 as a grid_sample grid [1, H2, W2, 2], and the overlap
    mask [1, 1, H2, W2] (pixels of view 2 that view 1 also sees)."""
    h2, w2 = view_2.image.shape[:2]
    h1, w1 = view_1.image.shape[:2]
    v, u = np.mgrid[0:h2, 0:w2].astype(np.float64)
    u1, v1 = view_1.to_view(*view_2.to_original(u, v))
    x = (u1 + 0.5) / w1 * 2 - 1
    y = (v1 + 0.5) / h1 * 2 - 1
    grid = torch.from_numpy(np.stack([x, y], -1)[None].astype(np.float32))
    inside = torch.from_numpy(((np.abs(x) <= 1) & (np.abs(y) <= 1))[None, None])
    return grid, inside
