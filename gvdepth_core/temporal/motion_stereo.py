"""Motion stereo: two views of a static scene from poses a known baseline apart are a stereo pair.

Each pixel's depth is searched along its epipolar line in a keyframe, within the band the filter already believes
(log depth ± ``band_sigmas`` σ), by a zero-mean SAD over a small window at a few depth hypotheses, refined to a
sub-step by a parabola. A match counts only where the band spans enough parallax (none near the epipole, where a
forward-moving camera sees no depth), the cost curve has a clear minimum inside the band (texture-less road and
repeated texture have none) and the image has texture there. Its σ in log depth follows from the parallax: a
match located to ``pixel_sigma`` px over a band that spans ``span`` px measures log depth to ``band · pixel_sigma /
span``. It enters the filter as one more measurement."""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np

from ..geometry.camera import Camera


@dataclass
class StereoConfig:
    #: the keyframe is the kept earlier frame farthest away (a forward-moving camera sees little parallax: the
    #: longest baseline measures most) within these bounds (m)
    min_baseline_m: float = 0.3
    max_baseline_m: float = 2.5
    #: earlier frames kept as keyframe candidates
    keyframes: int = 6
    #: the search band: the filter's log depth ± this many σ
    band_sigmas: float = 2.5
    #: depth hypotheses across the band
    hypotheses: int = 13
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

    def __post_init__(self) -> None:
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
        self._frames.append(frame)

    def keyframe_for(self, world_from_camera: np.ndarray, camera: Camera) -> Keyframe | None:
        """The kept frame of this camera farthest from the pose within the baseline bounds, or None."""
        best, best_baseline = None, 0.0
        for frame in self._frames:
            same = (frame.camera.width, frame.camera.height) == (camera.width, camera.height)
            baseline = float(np.linalg.norm(frame.world_from_camera[:3, 3] - world_from_camera[:3, 3]))
            if same and self.config.min_baseline_m <= baseline <= self.config.max_baseline_m and baseline > best_baseline:
                best, best_baseline = frame, baseline
        return best

    def refine(self, log_depth: np.ndarray, variance: np.ndarray, valid: np.ndarray, gray: np.ndarray,
               camera: Camera, world_from_camera: np.ndarray) -> tuple[np.ndarray, np.ndarray, int, float]:
        """``log_depth`` / ``variance`` updated where a keyframe match measures; the current frame is kept as a
        keyframe for later frames. Returns (log depth, variance, pixels updated, baseline m)."""
        gray = np.asarray(gray, np.float32)
        if gray.shape != log_depth.shape:
            raise ValueError(f"grey image {gray.shape} is not the depth's {log_depth.shape}")
        keyframe = self.keyframe_for(world_from_camera, camera)
        self.add_keyframe(Keyframe(gray, camera, np.array(world_from_camera, np.float64)))
        if keyframe is None:
            return log_depth, variance, 0, 0.0
        measured, measured_variance, ok = self.match(log_depth, variance, valid, gray, camera, keyframe,
                                                     np.linalg.inv(keyframe.world_from_camera) @ world_from_camera)
        with np.errstate(invalid="ignore", divide="ignore"):
            gain = np.where(ok, variance / (variance + measured_variance), 0.0)
            out = np.where(ok, log_depth + gain * (measured - log_depth), log_depth).astype(np.float32)
            out_variance = np.where(ok, variance * measured_variance / (variance + measured_variance), variance)
        baseline = float(np.linalg.norm(keyframe.world_from_camera[:3, 3] - world_from_camera[:3, 3]))
        return out, out_variance.astype(np.float32), int(ok.sum()), baseline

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
        for k, step in enumerate(steps):
            z = np.exp(centre + step * sigma)
            x, y, d = (turned[0] * z + shift[0], turned[1] * z + shift[1], turned[2] * z + shift[2])
            with np.errstate(invalid="ignore", divide="ignore"):
                u = (kcam.fx * x / d + kcam.cx).astype(np.float32)
                v = (kcam.fy * y / d + kcam.cy).astype(np.float32)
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
        with np.errstate(invalid="ignore", divide="ignore"):
            measured_variance = np.square(2 * cfg.band_sigmas * sigma * cfg.pixel_sigma / span)
        ok = (valid & inside & interior & (span >= cfg.min_parallax_px) & (curvature > 0) &
              (away > cfg.uniqueness * c_best + 1e-6) & (texture >= cfg.min_texture) & np.isfinite(measured_variance))
        return measured.astype(np.float32), measured_variance.astype(np.float32), ok
