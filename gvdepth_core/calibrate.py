"""Camera height and pitch from LiDAR ground points (the paper's Algorithm 1, without a segmentation network).

Per frame: LiDAR points in the camera frame; candidates below the camera and nearer than ``max_depth_m``;
a RANSAC plane whose normal is within ``max_tilt_deg`` of vertical; a least-squares refit on the inliers.
The inlier band (``inlier_m``, 2 cm) is about a LiDAR's range noise: a wider band lets a road that bends
within 20 m pull the plane into a compromise between its near and far parts (on the DDAD scene a 5 cm band
gave 1.537 m and -1.6°, where the ground under the car and the camera's mounting give 1.486 m and -0.6°).
The plane ``n·p + h = 0`` with the upward normal ``n = [n_x, -cos θ, sin θ]`` (see geometry.py) gives the
height ``h`` and the pitch ``θ = atan2(n_z, -n_y)``: negative when the camera looks down, the same sign as the
node's ``camera_pitch``. Roll (``atan2(n_x, -n_y)``) is reported, not used.
"""
from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

PITCH_CONVENTION = ("pitch_rad < 0: the camera looks down (rotation about the camera x axis); "
                    "the same sign as the node's camera_pitch")


@dataclass
class PlaneFit:
    name: str
    height_m: float
    pitch_rad: float
    roll_rad: float
    inliers: int
    candidates: int
    status: str = "ok"
    #: Unit upward normal n of the plane n·p + height_m = 0 in the input frame (None when no plane was found).
    normal: tuple[float, float, float] | None = None

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def height_at(self, point: np.ndarray) -> float:
        """Height of ``point`` (in the frame of the fitted points) above the plane."""
        if self.normal is None:
            raise ValueError(f"{self.name}: no plane ({self.status})")
        return float(np.dot(self.normal, point) + self.height_m)


def fit_ground_plane(points: np.ndarray, *, max_depth_m: float = 20.0, min_below_m: float = 0.3,
                     max_lateral_m: float = 10.0,
                     inlier_m: float = 0.02, max_tilt_deg: float = 10.0, iterations: int = 300,
                     seed: int = 0, name: str = "") -> PlaneFit:
    """Fit the ground plane to camera-frame points [N, 3] (optical frame, y down)."""
    pts = np.asarray(points, dtype=np.float64)[:, :3]
    keep = ((pts[:, 2] > 0.5) & (pts[:, 2] < max_depth_m) & (pts[:, 1] > min_below_m)
            & (np.abs(pts[:, 0]) < max_lateral_m) & np.isfinite(pts).all(1))
    cand = pts[keep]
    if len(cand) < 50:
        return PlaneFit(name, math.nan, math.nan, math.nan, 0, len(cand), f"only {len(cand)} candidate points")
    rng = np.random.default_rng(seed)
    cos_tilt = math.cos(math.radians(max_tilt_deg))
    best, best_count = None, 0
    for _ in range(iterations):
        a, b, c = cand[rng.choice(len(cand), 3, replace=False)]
        normal = np.cross(b - a, c - a)
        norm = np.linalg.norm(normal)
        if norm < 1e-9:
            continue
        normal /= norm
        if normal[1] > 0:
            normal = -normal  # point up, towards -y
        if -normal[1] < cos_tilt:
            continue  # the near-horizontal-ground prior
        offset = -normal @ a
        count = int((np.abs(cand @ normal + offset) < inlier_m).sum())
        if count > best_count:
            best, best_count = (normal, offset), count
    if best is None:
        return PlaneFit(name, math.nan, math.nan, math.nan, 0, len(cand), "no near-horizontal plane found")
    normal, offset = best
    inliers = cand[np.abs(cand @ normal + offset) < inlier_m]
    centroid = inliers.mean(0)
    normal = np.linalg.svd(inliers - centroid, full_matrices=False)[2][-1]
    if normal[1] > 0:
        normal = -normal
    height = float(-normal @ centroid)  # n·0 + h: the camera's height above the plane
    pitch = math.atan2(normal[2], -normal[1])
    roll = math.atan2(normal[0], -normal[1])
    return PlaneFit(name, height, pitch, roll, len(inliers), len(cand), normal=tuple(float(v) for v in normal))


@dataclass
class Calibration:
    height_m: float
    pitch_rad: float
    frames: list[PlaneFit]

    @property
    def pitch_deg(self) -> float:
        return math.degrees(self.pitch_rad)

    def to_json(self) -> dict[str, Any]:
        return {"height_m": self.height_m, "pitch_rad": self.pitch_rad, "pitch_deg": self.pitch_deg,
                "pitch_convention": PITCH_CONVENTION, "frames_used": sum(f.ok for f in self.frames),
                "per_frame": [{**asdict(f), "pitch_deg": math.degrees(f.pitch_rad) if f.ok else None}
                              for f in self.frames]}

    def histogram(self, path: str | Path) -> Path:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        ok = [f for f in self.frames if f.ok]
        fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
        axes[0].hist([f.height_m for f in ok], bins=20, color="tab:blue")
        axes[0].axvline(self.height_m, color="k", ls="--", label=f"median {self.height_m:.3f} m")
        axes[0].set_xlabel("camera height (m)")
        axes[1].hist([math.degrees(f.pitch_rad) for f in ok], bins=20, color="tab:orange")
        axes[1].axvline(self.pitch_deg, color="k", ls="--", label=f"median {self.pitch_deg:.2f}°")
        axes[1].set_xlabel("pitch (deg, negative looks down)")
        for ax in axes:
            ax.set_ylabel("frames")
            ax.legend()
        fig.suptitle(f"ground-plane calibration over {len(ok)} frames")
        fig.tight_layout()
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=100)
        plt.close(fig)
        return path


def calibrate(frames: Iterable[tuple[str, np.ndarray]], **fit_options: Any) -> Calibration:
    """Median height and pitch over (name, camera-frame points) frames."""
    return calibration_from_fits([fit_ground_plane(points, name=name, **fit_options) for name, points in frames])


def calibration_from_fits(fits: list[PlaneFit]) -> Calibration:
    """Median height and pitch of the frames that gave a plane (one bag's, or a fleet's pooled)."""
    ok = [f for f in fits if f.ok]
    if not ok:
        reasons = "; ".join(f"{f.name}: {f.status}" for f in fits[:5])
        raise ValueError(f"no frame gave a ground plane ({len(fits)} tried): {reasons}")
    return Calibration(float(np.median([f.height_m for f in ok])), float(np.median([f.pitch_rad for f in ok])), fits)
