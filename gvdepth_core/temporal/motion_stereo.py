"""Motion stereo: two views of a static scene from poses a known baseline apart are a stereo pair.

Each pixel's depth is searched along its epipolar line in a keyframe by a zero-mean SAD over a small window at a
set of depth hypotheses, refined to a sub-step by a parabola. ``search: wide`` sweeps the whole depth range
(log-spaced), so the match does not inherit the network's bias: on the city drive's held-out frames v2 puts near
obstacles ~25% too far with a σ/D of ~0.13, and a band of ±2.5σ around it misses the truth on 40% of them.
``search: band`` searches the filter's log depth ± ``band_sigmas`` σ (cheaper, for a model whose σ is honest). A
match counts only where the search spans enough parallax (none near the epipole, where a forward-moving camera
sees no depth), the cost curve has a clear minimum (texture-less road and repeated texture have none) and the
image has texture there. Its σ in log depth follows from the local parallax: a match located to ``pixel_sigma``
px where the epipolar position moves ``rate`` px per unit of log depth measures log depth to ``pixel_sigma /
rate``. It enters the filter as one more measurement."""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np

from ..geometry.camera import Camera


@dataclass
class StereoConfig:
    #: the keyframe is the latest kept frame at least ``min_baseline_m`` away (and at most ``max_baseline_m``): on
    #: the city drive a 0.4 m pair matched near obstacles to A.Rel 0.19 and a 1.3 m pair to 0.35 (a forward move
    #: scales near surfaces, which a fixed window does not follow)
    min_baseline_m: float = 0.3
    max_baseline_m: float = 2.5
    #: a second keyframe, the latest at least this far (m), matched too: surfaces beyond ~10 m move too little
    #: over the first one's baseline; 0: one keyframe
    far_baseline_m: float = 0.0
    #: earlier frames kept as keyframe candidates
    keyframes: int = 6
    #: ``wide``: hypotheses across ``depth_range_m``; ``band``: across the filter's log depth ± ``band_sigmas`` σ
    search: str = "wide"
    depth_range_m: tuple[float, float] = (1.5, 80.0)
    band_sigmas: float = 2.5
    #: depth hypotheses across the search
    hypotheses: int = 25
    #: the matching window (px, odd)
    window: int = 5
    #: how well a match is located (px): sets the measurement's σ
    pixel_sigma: float = 0.3
    #: a band spanning fewer pixels than this gets no update (near the epipole, or a tight prior already)
    min_parallax_px: float = 2.0
    #: the second-best cost away from the minimum must exceed the minimum by this factor
    uniqueness: float = 1.15
    #: mean absolute grey gradient (0-1 image) a pixel's window needs
    min_texture: float = 0.01
    #: a match that measures log depth worse than this (σ, from the local parallax) is dropped: near the epipole
    #: or far away the search spans pixels, yet the match's own depth barely moves the image
    max_sigma: float = 0.2
    #: a match farther than this from the filter's log depth is dropped as a mismatch (log units; 1.2: 3.3x); not a
    #: test in σ: v2's σ is overconfident, and a 3σ test threw away the city's corrections (near 0.245 -> 0.362)
    max_innovation: float = 1.2
    #: match on the image reduced by this factor (2: a quarter of the pixels; each match then covers 2x2 pixels)
    scale: int = 2

    def __post_init__(self) -> None:
        if self.search not in ("wide", "band") or not 0 < self.depth_range_m[0] < self.depth_range_m[1]:
            raise ValueError(f"StereoConfig: search must be wide or band with 0 < near < far, got {self.search!r} "
                             f"{self.depth_range_m}")
        if self.scale not in (1, 2, 3, 4):
            raise ValueError(f"StereoConfig: scale must be 1-4, got {self.scale}")
        if self.hypotheses < 5 or self.window < 3 or self.window % 2 == 0 or self.band_sigmas <= 0 or \
                self.pixel_sigma <= 0 or not 0 < self.min_baseline_m <= self.max_baseline_m or self.keyframes < 1 or \
                self.uniqueness < 1:
            raise ValueError(f"StereoConfig out of range: {self}")


@dataclass
class Keyframe:
    gray: np.ndarray  # H x W float32 in [0, 1]
    camera: Camera
    world_from_camera: np.ndarray


class MotionStereo:
    def __init__(self, config: StereoConfig | None = None):
        self.config = config or StereoConfig()
        self._frames: deque[Keyframe] = deque(maxlen=self.config.keyframes)

    def clear(self) -> None:
        self._frames.clear()

    def add_keyframe(self, frame: Keyframe) -> None:
        """Keep ``frame`` (at the matching resolution) as a keyframe candidate."""
        self._frames.append(frame)

    def remember(self, gray: np.ndarray, camera: Camera, world_from_camera: np.ndarray) -> None:
        """Keep a frame (grey image at ``camera``'s size) as a keyframe candidate, reduced to the matching scale."""
        small, small_camera = self._reduced(np.asarray(gray, np.float32), camera)
        self.add_keyframe(Keyframe(small, small_camera, np.array(world_from_camera, np.float64)))

    def _reduced(self, image: np.ndarray, camera: Camera) -> tuple[np.ndarray, Camera]:
        s = self.config.scale
        if s == 1:
            return image, camera
        size = (camera.width // s, camera.height // s)
        return cv2.resize(image, size, interpolation=cv2.INTER_AREA), camera.resize(*size)

    def keyframe_for(self, world_from_camera: np.ndarray, camera: Camera, min_baseline_m: float | None = None
                     ) -> Keyframe | None:
        """The latest kept frame of this camera at least ``min_baseline_m`` (the config's by default) and at most
        ``max_baseline_m`` from the pose, or None."""
        least = self.config.min_baseline_m if min_baseline_m is None else min_baseline_m
        for frame in reversed(self._frames):
            same = (frame.camera.width, frame.camera.height) == (camera.width, camera.height)
            baseline = float(np.linalg.norm(frame.world_from_camera[:3, 3] - world_from_camera[:3, 3]))
            if same and least <= baseline <= self.config.max_baseline_m:
                return frame
        return None

    def refine(self, log_depth: np.ndarray, variance: np.ndarray, valid: np.ndarray, gray: np.ndarray,
               camera: Camera, world_from_camera: np.ndarray, fixed: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray, int, float]:
        """``log_depth`` / ``variance`` updated where a keyframe match measures (never on ``fixed`` pixels: the
        filter's h/θ ground); the current frame is kept as a keyframe for later frames. Returns (log depth,
        variance, pixels updated, baseline m)."""
        gray = np.asarray(gray, np.float32)
        if gray.shape != log_depth.shape:
            raise ValueError(f"grey image {gray.shape} is not the depth's {log_depth.shape}")
        small_gray, small_camera = self._reduced(gray, camera)
        keyframes = [self.keyframe_for(world_from_camera, small_camera)]
        if self.config.far_baseline_m > 0:
            far = self.keyframe_for(world_from_camera, small_camera, self.config.far_baseline_m)
            if far is not None and far is not keyframes[0]:
                keyframes.append(far)
        keyframes = [k for k in keyframes if k is not None]
        self.add_keyframe(Keyframe(small_gray, small_camera, np.array(world_from_camera, np.float64)))
        updated = np.zeros(log_depth.shape, bool)
        for keyframe in keyframes:
            log_depth, variance, ok = self._fuse_match(log_depth, variance, valid, small_gray, small_camera, camera,
                                                       keyframe, world_from_camera, fixed)
            updated |= ok
        baseline = float(np.linalg.norm(keyframes[0].world_from_camera[:3, 3] - world_from_camera[:3, 3])) \
            if keyframes else 0.0
        return log_depth, variance, int(updated.sum()), baseline

    def _fuse_match(self, log_depth, variance, valid, small_gray, small_camera, camera, keyframe, world_from_camera,
                    fixed=None):
        """The match against one keyframe fused into ``log_depth`` / ``variance``; and where it was."""
        # the prior at the matching scale: means over whole, valid blocks
        weight, _ = self._reduced(valid.astype(np.float32), camera)
        with np.errstate(invalid="ignore", divide="ignore"):
            small_log = self._reduced(np.where(valid, log_depth, 0.0).astype(np.float32), camera)[0] / weight
            small_var = self._reduced(np.where(valid, variance, 0.0).astype(np.float32), camera)[0] / weight
        small_valid = weight > 0.99
        measured, measured_variance, ok = self.match(small_log, small_var, small_valid, small_gray, small_camera,
                                                     keyframe, np.linalg.inv(keyframe.world_from_camera) @ world_from_camera)
        if self.config.scale > 1:  # each match stands for its block
            full = (camera.width, camera.height)
            measured = cv2.resize(measured, full, interpolation=cv2.INTER_NEAREST)
            measured_variance = cv2.resize(measured_variance, full, interpolation=cv2.INTER_NEAREST)
            ok = cv2.resize(ok.astype(np.uint8), full, interpolation=cv2.INTER_NEAREST).astype(bool) & valid
        if fixed is not None:
            ok &= ~fixed
        with np.errstate(invalid="ignore", divide="ignore"):
            ok &= np.abs(measured - log_depth) <= self.config.max_innovation
            gain = np.where(ok, variance / (variance + measured_variance), 0.0)
            out = np.where(ok, log_depth + gain * (measured - log_depth), log_depth).astype(np.float32)
            out_variance = np.where(ok, variance * measured_variance / (variance + measured_variance), variance)
        return out, out_variance.astype(np.float32), ok

    def match(self, log_depth, variance, valid, gray, camera: Camera, keyframe: Keyframe, keyframe_from_current):
        """Per pixel: the matched log depth, its variance and whether it counts (see the module's docstring)."""
        cfg = self.config
        h, w = log_depth.shape
        # the hypotheses are set on the window's mean log depth and σ: the window's cost is summed per hypothesis,
        # so the pixels of one window must test the same depths (per-pixel priors scatter)
        size = (cfg.window, cfg.window)
        weight = cv2.blur(valid.astype(np.float32), size)
        with np.errstate(invalid="ignore", divide="ignore"):
            centre = cv2.blur(np.where(valid, log_depth, 0.0).astype(np.float32), size) / weight
            sigma = np.sqrt(cv2.blur(np.where(valid, variance, 0.0).astype(np.float32), size) / weight)
        valid = valid & (weight > 0.99)  # a window partly without depth: an edge of the prediction
        if cfg.search == "wide":  # one sweep for every pixel, whatever the prior says
            near, far = np.log(cfg.depth_range_m[0]), np.log(cfg.depth_range_m[1])
            centre = np.full((h, w), (near + far) / 2, np.float32)
            sigma = np.full((h, w), (far - near) / (2 * cfg.band_sigmas), np.float32)
        centre, sigma = np.where(valid, centre, 0.0).astype(np.float32), np.where(valid, sigma, 0.0).astype(np.float32)
        steps = np.linspace(-cfg.band_sigmas, cfg.band_sigmas, cfg.hypotheses, dtype=np.float32)
        rows, cols = np.mgrid[0:h, 0:w].astype(np.float32)
        ray_x, ray_y = (cols - camera.cx) / camera.fx, (rows - camera.cy) / camera.fy
        rotation, shift = keyframe_from_current[:3, :3].astype(np.float32), keyframe_from_current[:3, 3].astype(np.float32)
        # the keyframe's coordinates of a point at depth z along each ray: z * (R ray) + t
        turned = [rotation[i, 0] * ray_x + rotation[i, 1] * ray_y + rotation[i, 2] for i in range(3)]
        kcam = keyframe.camera
        mean_here = cv2.blur(gray, size)
        here = gray - mean_here
        costs = np.empty((cfg.hypotheses, h, w), np.float32)
        inside = np.ones((h, w), bool)
        ends = []
        def project(log_z):  # the keyframe pixel of each ray's point at depth exp(log_z), and its depth there
            z = np.exp(log_z)
            x, y, d = (turned[0] * z + shift[0], turned[1] * z + shift[1], turned[2] * z + shift[2])
            with np.errstate(invalid="ignore", divide="ignore"):
                return (kcam.fx * x / d + kcam.cx).astype(np.float32), (kcam.fy * y / d + kcam.cy).astype(np.float32), d

        for k, step in enumerate(steps):
            u, v, d = project(centre + step * sigma)
            inside &= (d > 0.1) & (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
            if k in (0, cfg.hypotheses - 1):
                ends.append((u, v))
            sample = cv2.remap(keyframe.gray, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            costs[k] = cv2.blur(np.abs(here - (sample - cv2.blur(sample, size))), size)
        span = np.hypot(ends[1][0] - ends[0][0], ends[1][1] - ends[0][1])
        best = np.argmin(costs, axis=0)
        interior = (best > 0) & (best < cfg.hypotheses - 1)
        b = np.clip(best, 1, cfg.hypotheses - 2)
        take = lambda i: np.take_along_axis(costs, i[None], 0)[0]  # noqa: E731
        c_minus, c_best, c_plus = take(b - 1), take(b), take(b + 1)
        curvature = c_minus - 2 * c_best + c_plus
        with np.errstate(invalid="ignore", divide="ignore"):
            delta = np.clip(0.5 * (c_minus - c_plus) / curvature, -0.5, 0.5)
        # the best cost away from the minimum's neighbours: a second valley means an ambiguous match
        index = np.arange(cfg.hypotheses)[:, None, None]
        away = np.where(np.abs(index - best[None]) > 1, costs, np.inf).min(axis=0)
        texture = cv2.blur(np.abs(cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3)) +
                           np.abs(cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3)), size) / 8.0
        step_size = float(steps[1] - steps[0])
        measured = centre + (steps[b] + delta * step_size) * sigma
        # the local parallax rate (px per unit of log depth) at the match: far from the camera it is much lower
        # than the search's average
        half = 0.5 * step_size * sigma
        u_near, v_near, _ = project(measured - half)
        u_far, v_far, _ = project(measured + half)
        with np.errstate(invalid="ignore", divide="ignore"):
            rate = np.hypot(u_far - u_near, v_far - v_near) / np.maximum(2 * half, 1e-6)
            measured_variance = np.square(cfg.pixel_sigma / rate)
        ok = (valid & inside & interior & (span >= cfg.min_parallax_px) & (curvature > 0) &
              (away > cfg.uniqueness * c_best + 1e-6) & (texture >= cfg.min_texture) & np.isfinite(measured_variance)
              & (measured_variance <= cfg.max_sigma ** 2))
        return measured.astype(np.float32), measured_variance.astype(np.float32), ok
