"""The per-pixel depth filter: the last filtered depth moved into the current frame by the camera's motion and
fused with the current prediction (and motion stereo, where it measures) by their uncertainties.

Each pixel holds a Gaussian in log depth: mean ``log d`` and variance ``(σ/d)²`` (a relative σ is what the network
predicts well and what survives a rigid motion). Per frame: the state is forward-warped into the current pose, its
variance inflated by a process noise (the world moves a little; the network's errors are correlated from frame to
frame, so no history is trusted forever), then fused with the current prediction. Where the two disagree by more
than ``reset_sigmas`` σ (a moving car, an occlusion edge) the current frame wins and the pixel's history restarts.
Where the motion is unknown, the time jumps or the camera turns sharply, the whole state restarts and the
single-frame depth is published; while the camera stands still nothing is fused (the same view again would only
repeat the network's error) and the single-frame depth is published too.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..geometry.camera import Camera
from .forward_warp import forward_warp
from .motion_stereo import MotionStereo, StereoConfig


@dataclass
class FilterConfig:
    #: relative σ added (in quadrature) to every pixel's history per second: how fast old evidence fades
    process_noise_per_s: float = 0.05
    #: an innovation beyond this many σ (history and prediction combined) restarts the pixel: wide, because motion
    #: stereo moves a pixel's history away from the network's biased prediction (3σ put the city's near obstacles
    #: back at the network's depth every few frames: A.Rel 0.263 against 0.243 at 5σ)
    reset_sigmas: float = 5.0
    #: the whole state restarts when consecutive frames are further apart than this (s) ...
    max_gap_s: float = 0.5
    #: ... or the camera turned by more than this between them (degrees) ...
    max_rotation_deg: float = 15.0
    #: ... or moved farther than this (m: 5 m in 0.1 s is 180 km/h): a localiser's jump, a bag that loops
    max_translation_m: float = 5.0
    #: below this translation (m) and rotation (0.5°) since the last fused frame the camera counts as still
    still_translation_m: float = 0.05
    #: the smallest relative σ a pixel's history may claim: the network's errors are not independent frame to frame
    min_relative_sigma: float = 0.02
    #: motion stereo (None: the filter alone)
    stereo: StereoConfig | None = field(default_factory=StereoConfig)
    #: where the prediction is within this share of the h/θ ground depth, the pixel is the vertical cue's ground:
    #: it publishes the prediction and motion stereo leaves it alone (the analytic ground is surer than a warped
    #: history, whose pose errors shift the road by rows, or than a match on texture-less road; with the city's
    #: calibrated pitch the filter alone took its ground 0.082 -> 0.103); 0: none
    keep_ground: float = 0.05
    #: carry each pixel's history into the next frame; False leaves motion stereo on each frame's own prediction
    #: (the ablation that tells the two apart)
    propagate: bool = True

    def __post_init__(self) -> None:
        checks = {"process_noise_per_s": self.process_noise_per_s >= 0, "reset_sigmas": self.reset_sigmas > 0,
                  "max_gap_s": self.max_gap_s > 0, "max_rotation_deg": 0 < self.max_rotation_deg <= 180,
                  "max_translation_m": self.max_translation_m > 0,
                  "still_translation_m": self.still_translation_m >= 0, "min_relative_sigma": self.min_relative_sigma > 0,
                  "keep_ground": 0 <= self.keep_ground < 1}
        bad = [name for name, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"FilterConfig: out of range: {', '.join(f'{n}={getattr(self, n)}' for n in bad)}")


@dataclass
class FilterStep:
    """One frame's filtered maps (network resolution) and what the filter did."""

    depth: np.ndarray
    sigma: np.ndarray
    #: frames of history behind each pixel (0: this frame's prediction alone)
    age: np.ndarray
    #: why the state restarted this frame ("" where it did not): "first frame", "no motion", "time jump", ...
    reset: str
    #: pixels with history / pixels with depth
    history_share: float
    #: pixels whose history restarted on disagreement (a moving object, an occlusion edge)
    pixel_resets: int
    #: pixels motion stereo updated, and the keyframe's baseline (m; 0 without one)
    stereo_pixels: int = 0
    keyframe_baseline_m: float = 0.0
    #: the camera counted as still: the prediction is published as it is
    still: bool = False
    #: time motion stereo took this frame (ms; part of the filter's)
    stereo_ms: float = 0.0

    def diagnostics(self) -> dict[str, float | int | str]:
        return {"reset": self.reset, "history_share": round(self.history_share, 4), "pixel_resets": self.pixel_resets,
                "stereo_pixels": self.stereo_pixels, "keyframe_baseline_m": round(self.keyframe_baseline_m, 3),
                "still": self.still, "mean_age": float(np.mean(self.age)) if self.age.size else 0.0,
                "stereo_ms": round(self.stereo_ms, 2)}


def rotation_deg(transform: np.ndarray) -> float:
    """The rotation angle of a 4x4 transform (degrees)."""
    cos = (np.trace(transform[:3, :3]) - 1.0) / 2.0
    return math.degrees(math.acos(max(-1.0, min(1.0, cos))))


class DepthFilter:
    """Feed it every frame in time order with :meth:`update`; it keeps the state of one camera."""

    def __init__(self, config: FilterConfig | None = None):
        self.config = config or FilterConfig()
        self.stereo = MotionStereo(self.config.stereo) if self.config.stereo is not None else None
        self.resets = 0
        self._clear()

    def _clear(self) -> None:
        self._log_depth = self._variance = self._age = None
        self._camera = self._pose = self._stamp_ns = None

    def reset(self) -> None:
        """Forget the history (the next frame publishes its prediction alone)."""
        self._clear()
        if self.stereo is not None:
            self.stereo.clear()

    def update(self, depth: np.ndarray, sigma: np.ndarray, camera: Camera, stamp_ns: int,
               world_from_camera: np.ndarray | None, gray: np.ndarray | None = None) -> FilterStep:
        """The filtered depth and σ of a frame: ``depth`` and ``sigma`` (H x W, m, the single-frame prediction at
        ``camera``'s size), its stamp, the camera's pose (4x4, world from REP-103 optical; None: unknown) and its
        grey image (H x W float32 in [0, 1], for motion stereo; None: no motion stereo)."""
        cfg = self.config
        depth = np.asarray(depth, np.float32)
        sigma = np.asarray(sigma, np.float32)
        if depth.shape != (camera.height, camera.width) or sigma.shape != depth.shape:
            raise ValueError(f"depth {depth.shape} and sigma {sigma.shape} must be the camera's {camera.height}x{camera.width}")
        with np.errstate(invalid="ignore", divide="ignore"):
            valid = np.isfinite(depth) & (depth > 0) & np.isfinite(sigma) & (sigma > 0)
            measured = np.where(valid, np.log(np.where(valid, depth, 1.0)), np.nan).astype(np.float32)
            variance = np.where(valid, np.square(np.maximum(sigma / np.where(valid, depth, 1.0),
                                                            cfg.min_relative_sigma)), np.nan).astype(np.float32)
        reason = self._restart_reason(camera, stamp_ns, world_from_camera)
        if reason:
            return self._restart(depth, sigma, measured, variance, valid, camera, stamp_ns, world_from_camera, gray,
                                 reason)
        relative = np.linalg.inv(world_from_camera) @ self._pose  # current from the state's camera
        if np.linalg.norm(relative[:3, 3]) < cfg.still_translation_m and rotation_deg(relative) < 0.5:
            # the history waits where it is, as fresh as the last frame: a robot that stops at a light and drives
            # on keeps it rather than restarting on the gap
            self._stamp_ns = int(stamp_ns)
            out = FilterStep(depth, sigma, np.zeros(depth.shape, np.int16), "", 0.0, 0, still=True)
            return out
        if not cfg.propagate:  # every pixel starts afresh; motion stereo still refines it below
            prior_depth = np.full(depth.shape, np.nan, np.float32)
            prior_variance = prior_age = prior_depth
        else:
            prior_depth, (prior_variance, prior_age) = forward_warp(np.exp(self._log_depth), self._camera, relative,
                                                                    self._variance, self._age.astype(np.float32))
        dt = (stamp_ns - self._stamp_ns) * 1e-9
        with np.errstate(invalid="ignore", divide="ignore"):
            prior = np.log(prior_depth)
            prior_variance = prior_variance + (cfg.process_noise_per_s ** 2) * dt
            innovation = measured - prior
            has_prior = np.isfinite(prior) & valid
            agree = has_prior & (np.abs(innovation) <= cfg.reset_sigmas * np.sqrt(prior_variance + variance))
            gain = np.where(agree, prior_variance / (prior_variance + variance), 0.0)
            log_depth = np.where(agree, prior + gain * innovation, measured)
            post_variance = np.where(agree, prior_variance * variance / (prior_variance + variance), variance)
        post_variance = np.maximum(post_variance, cfg.min_relative_sigma ** 2)
        ground = self._ground(measured, camera)
        agree &= ~ground
        log_depth = np.where(ground, measured, log_depth)
        post_variance = np.where(ground, np.maximum(variance, cfg.min_relative_sigma ** 2), post_variance)
        age = np.where(agree, np.nan_to_num(prior_age) + 1, 0).astype(np.int16)
        stereo_pixels, baseline, stereo_ms = 0, 0.0, 0.0
        if self.stereo is not None and gray is not None:
            start = time.perf_counter()
            log_depth, post_variance, stereo_pixels, baseline = self.stereo.refine(
                log_depth, post_variance, valid, gray, camera, world_from_camera, fixed=ground)
            stereo_ms = (time.perf_counter() - start) * 1e3
        self._keep(log_depth, post_variance, age, valid, camera, stamp_ns, world_from_camera)
        count = max(int(valid.sum()), 1)
        return FilterStep(*self._published(log_depth, post_variance, valid), age, "",
                          float(agree.sum()) / count, int((has_prior & ~agree).sum()), stereo_pixels, baseline,
                          stereo_ms=stereo_ms)

    def _ground(self, measured: np.ndarray, camera: Camera) -> np.ndarray:
        """The pixels whose prediction is the h/θ ground's depth (within ``keep_ground``)."""
        if self.config.keep_ground <= 0:
            return np.zeros(measured.shape, bool)
        analytic = np.log(camera.ground_depth(np.arange(measured.shape[0], dtype=np.float64)))[:, None]
        with np.errstate(invalid="ignore"):
            return np.abs(measured - analytic) < np.log1p(self.config.keep_ground)

    # ---- the state ------------------------------------------------------------------------------------------
    def _restart_reason(self, camera: Camera, stamp_ns: int, world_from_camera: np.ndarray | None) -> str:
        if world_from_camera is None:
            return "no motion"
        if self._pose is None:
            return "first frame"
        if (camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy) != (
                self._camera.width, self._camera.height, self._camera.fx, self._camera.fy, self._camera.cx, self._camera.cy):
            return "camera changed"
        dt = (stamp_ns - self._stamp_ns) * 1e-9
        if dt <= 0:
            return "time went back"
        if dt > self.config.max_gap_s:
            return "time jump"
        moved = np.linalg.inv(world_from_camera) @ self._pose
        if rotation_deg(moved) > self.config.max_rotation_deg:
            return "large rotation"
        if np.linalg.norm(moved[:3, 3]) > self.config.max_translation_m:
            return "pose jump"
        return ""

    def _restart(self, depth, sigma, measured, variance, valid, camera, stamp_ns, world_from_camera, gray,
                 reason) -> FilterStep:
        self.resets += 1
        self.reset()
        age = np.zeros(measured.shape, np.int16)
        if world_from_camera is not None:
            self._keep(measured, variance, age, valid, camera, stamp_ns, world_from_camera)
            if self.stereo is not None and gray is not None:
                self.stereo.remember(gray, camera, world_from_camera)
        return FilterStep(depth, sigma, age, reason, 0.0, 0)  # the prediction itself: nothing stale

    def _keep(self, log_depth, variance, age, valid, camera, stamp_ns, world_from_camera) -> None:
        self._log_depth = np.where(valid, log_depth, np.nan).astype(np.float32)
        self._variance = variance.astype(np.float32)
        self._age = age
        self._camera, self._pose, self._stamp_ns = camera, np.array(world_from_camera, np.float64), int(stamp_ns)

    @staticmethod
    def _published(log_depth, variance, valid) -> tuple[np.ndarray, np.ndarray]:
        with np.errstate(invalid="ignore"):
            depth = np.where(valid, np.exp(log_depth), np.nan).astype(np.float32)
            return depth, (depth * np.sqrt(variance)).astype(np.float32)
