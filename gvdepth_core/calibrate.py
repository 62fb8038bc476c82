"""Camera height and pitch: from LiDAR ground points (the paper's Algorithm 1, without a segmentation network), or,
without a LiDAR, from the camera's own motion (:func:`calibrate_from_motion`, at the end of this module).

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
from collections import deque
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
    #: (height m, pitch rad) the robot's TF gave the frame (``--ground-frame``), to hold the fit against
    tf_mounting: tuple[float, float] | None = None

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

    def tf_comparison(self) -> dict[str, float] | None:
        """The median mounting the robot's TF gave the fitted frames, and the fit minus it (None without TF)."""
        given = [f.tf_mounting for f in self.frames if f.ok and f.tf_mounting is not None]
        if not given:
            return None
        height, pitch = (float(np.median(values)) for values in zip(*given))
        return {"tf_height_m": height, "tf_pitch_rad": pitch, "height_difference_m": self.height_m - height,
                "pitch_difference_deg": math.degrees(self.pitch_rad - pitch)}

    def to_json(self) -> dict[str, Any]:
        return {"height_m": self.height_m, "pitch_rad": self.pitch_rad, "pitch_deg": self.pitch_deg,
                **({"tf": self.tf_comparison()} if self.tf_comparison() else {}),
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


# ---- without a LiDAR: the ground plane from the camera's own motion ----------------------------------------------------
#: the camera must move this far between the two frames of a pair (m): the plane's scale comes from the baseline
MIN_BASELINE_M = 0.5


#: where the road is in a forward-looking vehicle camera: the image's lower part from this share of its height, the
#: central share of its width (the road ahead, past the bonnet and the kerbs' parked cars)
GROUND_REGION = (0.65, 0.7)


def optical_flow(first: np.ndarray, second: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(forward, backward) dense flow between two grey frames: DIS at full resolution. Its default stops a level above
    it, and there its flow of the near road came out 1-3% short on a rendered drive: 1-3% of camera height."""
    import cv2

    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    dis.setFinestScale(0)
    return dis.calc(first, second, None), dis.calc(second, first, None)


def dense_matches(first: np.ndarray, second: np.ndarray, step: int = 4, max_round_trip_px: float = 0.3,
                  flow: tuple[np.ndarray, np.ndarray] | None = None,
                  region: tuple[float, float] = (0.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """Pixels of grey ``first`` on a ``step`` grid inside ``region`` (from that share of the height down, the central
    share of the width), matched into ``second`` by dense optical flow (OpenCV's DIS), kept where the backward flow
    returns within ``max_round_trip_px``: ([N, 2], [N, 2]). ``flow``: (forward, backward) flows already computed."""
    import cv2

    if flow is None:
        flow = optical_flow(first, second)
    forward, backward = flow
    height, width = first.shape
    top, share = region
    v, u = np.mgrid[int(top * height):height - step:step,
                    int(width * (0.5 - share / 2)):int(width * (0.5 + share / 2)):step].astype(np.float32)
    u, v = u.ravel(), v.ravel()
    moved = forward[v.astype(int), u.astype(int)]
    u2, v2 = u + moved[:, 0], v + moved[:, 1]
    inside = (u2 >= 0) & (u2 < width - 1) & (v2 >= 0) & (v2 < height - 1)
    back = cv2.remap(backward, u2[None], v2[None], cv2.INTER_LINEAR)[0]
    keep = inside & (np.hypot(moved[:, 0] + back[:, 0], moved[:, 1] + back[:, 1]) < max_round_trip_px)
    return np.c_[u, v][keep], np.c_[u2, v2][keep]


def relative_pose(pixels_a: np.ndarray, pixels_b: np.ndarray, K: np.ndarray, baseline_m: float) -> np.ndarray:
    """``b_from_a`` (4x4) of a moving camera: rotation and the direction of travel from the images (the essential
    matrix of the matches), the length from the ego-motion (``baseline_m``). Odometry's rotation between two frames
    0.2 s apart errs by a tenth of a degree or more (1-2 px at f = 720 px, KITTI's OXTS): too much for a plane."""
    import cv2

    E, inliers = cv2.findEssentialMat(pixels_a, pixels_b, K, cv2.RANSAC, 0.999, 0.5)
    if E is None or E.shape != (3, 3):
        raise ValueError("no essential matrix: too few matches or no motion between the frames")
    _, R, t, _ = cv2.recoverPose(E, pixels_a, pixels_b, K, mask=inliers)
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = R, t.ravel() * baseline_m
    return out


def plane_from_motion(first: np.ndarray, second: np.ndarray, K: np.ndarray, baseline_m: float, name: str = "",
                      **fit: Any) -> PlaneFit:
    """The ground plane of grey frame ``first`` from it and a later frame ``second`` of the same camera that moved
    ``baseline_m`` between them: dense matches over the whole image give the relative pose (:func:`relative_pose`),
    those in :data:`GROUND_REGION` the plane (:func:`fit_ground_from_motion`)."""
    import cv2

    if baseline_m < MIN_BASELINE_M:
        return PlaneFit(name, math.nan, math.nan, math.nan, 0, 0, f"baseline {baseline_m:.2f} m is under {MIN_BASELINE_M} m")
    flow = optical_flow(first, second)
    all_a, all_b = dense_matches(first, second, step=8, flow=flow)
    try:
        b_from_a = relative_pose(all_a, all_b, K, baseline_m)
    except (ValueError, cv2.error) as err:
        return PlaneFit(name, math.nan, math.nan, math.nan, 0, 0, str(err))
    ground_a, ground_b = dense_matches(first, second, flow=flow, region=GROUND_REGION)
    first_fit = fit_ground_from_motion(ground_a, ground_b, K, b_from_a, name=name, **fit)
    if not first_fit.ok:
        return first_fit
    b_from_a = refine_pose_on_plane(all_a, all_b, ground_a, ground_b, K, b_from_a, first_fit)
    return fit_ground_from_motion(ground_a, ground_b, K, b_from_a, name=name, **fit)


def _epipolar_px(E: np.ndarray, rays_a: np.ndarray, rays_b: np.ndarray, focal: float) -> np.ndarray:
    """Sampson distances (px at ``focal``) of ray pairs to the essential matrix ``E``."""
    line_b, line_a = rays_a @ E.T, rays_b @ E
    numerator = np.einsum("ij,ij->i", rays_b, line_b)
    return focal * numerator / np.sqrt(line_b[:, 0] ** 2 + line_b[:, 1] ** 2 + line_a[:, 0] ** 2 + line_a[:, 1] ** 2)


def refine_pose_on_plane(all_a, all_b, ground_a, ground_b, K: np.ndarray, b_from_a: np.ndarray, plane: PlaneFit,
                         iterations: int = 10) -> np.ndarray:
    """The relative pose refined jointly with the ground plane (Gauss-Newton over rotation, direction of travel and
    the plane, length fixed): every match's epipolar distance and the plane's inliers' transfer error, each relative
    to its parallax as the fit weighs it. The essential matrix alone leaves the direction of travel a degree loose on
    texture-poor roads, and a degree of it is a degree of pitch."""
    import cv2

    baseline = float(np.linalg.norm(b_from_a[:3, 3]))
    K_inv = np.linalg.inv(K)
    rays = [np.c_[p, np.ones(len(p))] @ K_inv.T for p in (all_a, all_b, ground_a)]
    rotation0, direction0 = b_from_a[:3, :3], b_from_a[:3, 3] / baseline
    # the direction of travel in two angles about its start; the rotation as a vector about its start
    basis = np.linalg.svd(direction0[None])[2][1:]
    m0 = -np.asarray(plane.normal) / plane.height_m
    parallax = np.linalg.norm(_transfer(np.zeros(3), rays[2], rotation0, direction0 * baseline, K) - ground_b, axis=1)
    focal = float(K[0, 0])

    def pose(x):
        direction = direction0 + basis.T @ x[3:5]
        return cv2.Rodrigues(x[:3])[0] @ rotation0, direction / np.linalg.norm(direction) * baseline

    def residuals(x, inliers):
        R, t = pose(x)
        E = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]) @ R
        epipolar = _epipolar_px(E, rays[0], rays[1], focal)
        transfer = (_transfer(x[5:], rays[2][inliers], R, t, K) - ground_b[inliers]) \
            * (np.median(parallax[inliers]) / parallax[inliers])[:, None]
        return np.r_[epipolar, transfer.ravel()]

    x = np.r_[np.zeros(5), m0]
    error = np.linalg.norm(_transfer(m0, rays[2], rotation0, direction0 * baseline, K) - ground_b, axis=1)
    inliers = np.flatnonzero(error < 0.03 * parallax)
    epipolar_inliers = np.abs(_epipolar_px(np.array([[0, -direction0[2], direction0[1]], [direction0[2], 0, -direction0[0]],
                                                     [-direction0[1], direction0[0], 0]]) @ rotation0,
                                           rays[0], rays[1], focal)) < 1.0
    rays[0], rays[1] = rays[0][epipolar_inliers], rays[1][epipolar_inliers]
    if len(inliers) < 10 or len(rays[0]) < 20:
        return b_from_a
    for _ in range(iterations):
        r = residuals(x, inliers)
        J = np.empty((len(r), len(x)))
        for k in range(len(x)):
            step = np.zeros(len(x))
            step[k] = 1e-6 * max(1.0, abs(x[k]))
            J[:, k] = (residuals(x + step, inliers) - r) / step[k]
        delta = np.linalg.lstsq(J, -r, rcond=None)[0]
        x = x + delta
        if np.abs(delta).max() < 1e-9:
            break
    R, t = pose(x)
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = R, t
    return out


def _plane_rows(rays_a: np.ndarray, rays_b: np.ndarray, rotation: np.ndarray, translation: np.ndarray):
    """The linear system of the plane ``m·p = 1`` seen from both frames: a point on it maps ``b ~ (R + t mᵀ) a``, so
    ``(b × t)(aᵀ m) = -(b × R a)``: two independent rows per match ([2N, 3], [2N])."""
    rotated = rays_a @ rotation.T
    bt = np.cross(rays_b, translation)
    lhs = bt[:, :, None] * rays_a[:, None, :]  # [N, 3, 3]: (b × t) aᵀ
    rhs = -np.cross(rays_b, rotated)
    return lhs[:, :2].reshape(-1, 3), rhs[:, :2].reshape(-1)


def _transfer(m: np.ndarray, rays_a, rotation, translation, K) -> np.ndarray:
    """Where the plane ``m·p = 1`` carries frame-a rays in frame b (pixels; inf behind the camera). ``m = 0`` is the
    plane at infinity: the rotation alone."""
    mapped = rays_a @ (rotation + np.outer(translation, m)).T @ K.T
    with np.errstate(divide="ignore", invalid="ignore"):
        projected = mapped[:, :2] / mapped[:, 2:3]
    return np.where(mapped[:, 2:3] > 0, projected, np.inf)


def fit_ground_from_motion(pixels_a: np.ndarray, pixels_b: np.ndarray, K: np.ndarray, b_from_a: np.ndarray, *,
                           name: str = "", inlier_share: float = 0.03, min_parallax_px: float = 8.0,
                           max_tilt_deg: float = 10.0, height_range_m: tuple[float, float] = (0.1, 5.0),
                           iterations: int = 500, seed: int = 0) -> PlaneFit:
    """The ground plane from features matched between two frames of a moving camera with known metric motion
    ``b_from_a`` (4x4: frame-a points into frame b): the plane whose homography ``K (R + t mᵀ) K⁻¹`` carries the
    most matches (RANSAC over 3 matches, normal within ``max_tilt_deg`` of vertical, then least squares on the
    inliers). The motion's length gives the metric scale: no LiDAR, no model.

    Only matches with ``min_parallax_px`` or more of parallax (their motion beyond what the rotation alone explains)
    take part, and a match is an inlier when the plane predicts its parallax to ``inlier_share`` of it: parallax is
    inversely proportional to depth, so this is a band of ``inlier_share`` in depth at every distance (a band in
    pixels would let the far road, where every plane fits, outvote the near road that decides the height). Returns
    the plane as :func:`fit_ground_plane` does (``n·p + h = 0`` in frame a)."""
    rotation, translation = b_from_a[:3, :3], b_from_a[:3, 3]
    if np.linalg.norm(translation) < MIN_BASELINE_M:
        return PlaneFit(name, math.nan, math.nan, math.nan, 0, len(pixels_a),
                        f"baseline {np.linalg.norm(translation):.2f} m is under {MIN_BASELINE_M} m")
    K_inv = np.linalg.inv(K)
    rays_a = np.c_[pixels_a, np.ones(len(pixels_a))] @ K_inv.T
    parallax = np.linalg.norm(_transfer(np.zeros(3), rays_a, rotation, translation, K) - pixels_b, axis=1)
    keep = parallax >= min_parallax_px
    pixels_a, pixels_b, rays_a, parallax = pixels_a[keep], pixels_b[keep], rays_a[keep], parallax[keep]
    if len(pixels_a) < 20:
        return PlaneFit(name, math.nan, math.nan, math.nan, 0, len(pixels_a),
                        f"only {len(pixels_a)} tracked features with {min_parallax_px:g} px of parallax")
    rays_b = np.c_[pixels_b, np.ones(len(pixels_b))] @ K_inv.T
    lhs, rhs = _plane_rows(rays_a, rays_b, rotation, translation)

    def inliers_of(m):
        error = np.linalg.norm(_transfer(m, rays_a, rotation, translation, K) - pixels_b, axis=1)
        return np.flatnonzero(error < inlier_share * parallax)

    cos_tilt = math.cos(math.radians(max_tilt_deg))
    lo, hi = height_range_m
    rng = np.random.default_rng(seed)
    best, best_count = None, 0
    for _ in range(iterations):
        pick = rng.choice(len(pixels_a), 3, replace=False)
        rows = np.r_[2 * pick, 2 * pick + 1]
        m = np.linalg.lstsq(lhs[rows], rhs[rows], rcond=None)[0]
        norm = np.linalg.norm(m)
        if not np.isfinite(norm) or not 1 / hi <= norm <= 1 / lo or m[1] / norm < cos_tilt:  # m points down: +y
            continue
        count = len(inliers_of(m))
        if count > best_count:
            best, best_count = m, count
    if best is None or best_count < 10:
        return PlaneFit(name, math.nan, math.nan, math.nan, best_count, len(pixels_a), "no near-horizontal plane found")
    m = best
    for _ in range(3):  # least squares on the inliers (each row weighted by 1/parallax: a band in depth), again
        inliers = inliers_of(m)
        weight = np.repeat(1.0 / parallax[inliers], 2)
        rows = np.r_[2 * inliers[:, None], 2 * inliers[:, None] + 1].T.ravel()
        m = np.linalg.lstsq(lhs[rows] * weight[:, None], rhs[rows] * weight, rcond=None)[0]
    normal, height = -m / np.linalg.norm(m), 1.0 / np.linalg.norm(m)  # m·p = 1  <=>  n·p + h = 0
    pitch = math.atan2(normal[2], -normal[1])
    roll = math.atan2(normal[0], -normal[1])
    return PlaneFit(name, float(height), pitch, roll, len(inliers), len(pixels_a), normal=tuple(float(v) for v in normal))


def calibrate_from_motion(samples: Iterable[Any], pose_at, min_baseline_m: float = 0.6, max_gap: int = 10,
                          progress=None, **fit: Any) -> Calibration:
    """Camera height and pitch without a LiDAR: each frame's ground plane from it and the first later frame at least
    ``min_baseline_m`` away along the ego-motion (``pose_at(stamp_ns)``: world_from_camera, 4x4), the median over
    the frames, as :func:`calibration_from_fits` takes it. ``samples``: in time order, each with ``image`` (RGB),
    ``camera`` (its pinhole K) and ``stamp_ns``."""
    import cv2

    waiting: deque = deque()  # frames still looking for their partner: (name, grey, K, position)
    fits: list[PlaneFit] = []

    def close(entry, reason):
        fits.append(PlaneFit(entry[0], math.nan, math.nan, math.nan, 0, 0, reason))

    for sample in samples:
        position = np.asarray(pose_at(sample.stamp_ns))[:3, 3]
        grey = cv2.cvtColor(sample.image, cv2.COLOR_RGB2GRAY)
        while waiting:
            name, first, K, start, age = waiting[0]
            baseline = float(np.linalg.norm(position - start))
            if baseline < min_baseline_m and age < max_gap:
                break
            waiting.popleft()
            if baseline < min_baseline_m:
                close((name,), f"moved {baseline:.2f} m in {max_gap} frames (under {min_baseline_m} m)")
            else:
                fits.append(plane_from_motion(first, grey, K, baseline, name=name, **fit))
            if progress:
                progress(len(fits))
        for entry in waiting:
            entry[4] += 1
        waiting.append([sample.name, grey, sample.camera.K, position, 1])
    for entry in waiting:
        close(entry, "no later frame far enough along the ego-motion")
    return calibration_from_fits(fits)
