#!/usr/bin/env python3
"""Robot bags: real frames recorded as robots record them, replayed and calibrated, against the targets a robot's bags must meet.

For each source, real frames none of the bundled model was trained on are written three ways:
- ``robot``: the frames as a raw camera with a real lens sees them (distorted with the named lens), JPEG
  CompressedImage on /camera/image_raw/compressed, the raw camera's CameraInfo (D, K, P), LiDAR in lidar_link and the
  robot's description on /tf_static (base_footprint -> base_link -> camera_link -> camera_optical_frame, mounted at
  the frames' own LiDAR ground plane); replayed with --ground-frame base_footprint;
- ``undistorted``: the same distorted JPEG frames undistorted beforehand (cv2.undistort to P, an independent OpenCV
  path), written as pinhole raw Images, replayed with h and θ as params;
- ``original``: the frames as they were (rectified pinhole), for what the lens's borders cost.

Then: ``calibrate`` (LiDAR) on each robot bag against the mounting it was made with; a KITTI drive as JPEG against
the same drive raw; ``calibrate --no-lidar`` on the drive as a camera-only bag with /tf against the LiDAR calibration
of the same frames. Prints tables, writes JSON.

    python bench/robot_bags.py --json docs/results/robot_bags.json [--markdown docs/results/robot_bags.md]
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from gvdepth_core.calibrate import calibrate_from_motion, calibration_from_fits, fit_ground_plane  # noqa: E402
from gvdepth_core.inference.checkpoint import bundled_checkpoint  # noqa: E402
from gvdepth_core.data.base import FrameRange  # noqa: E402
from gvdepth_core.inference.predictor import Predictor  # noqa: E402
from gvdepth_core.inference.rectify import Lens  # noqa: E402

SHARED = REPO.parent / "shared" / "data"
DRIVE = SHARED / "kitti_raw" / "2011_09_26" / "2011_09_26_drive_0005_sync"
SFND = SHARED / "kitti_raw" / "2011_09_26" / "2011_09_26_drive_sfnd_sync"
DDAD = SHARED / "ddad_format" / "test_scene" / "scene_01"

#: (name, frames, lens model, coefficients, what it stands for); none of these frames was trained on
SOURCES = (
    ("city drive 0005, frames 90-109", "drive", "plumb_bob", (-0.13, 0.02, 0.0003, -0.0002, 0.0),
     "an off-road Basler-like lens (k1 -0.13)"),
    ("DDAD scene_01, CAMERA_01", "ddad", "plumb_bob", (-0.58, 0.35, 0.0, 0.0, 0.0),
     "a strong barrel lens (k1 -0.58)"),
    ("sfnd drive, frames 60-76", "sfnd", "equidistant", (0.08, 0.01, 0.0, 0.0), "a fisheye (equidistant) lens"),
)


def frames_of(kind: str):
    from gvdepth_core.data.ddad import DDADScene
    from gvdepth_core.data.kitti import KittiRaw

    if kind == "drive":
        return FrameRange(KittiRaw(DRIVE), 90, 109)
    if kind == "sfnd":
        return FrameRange(KittiRaw(SFND), 60, 76)
    return DDADScene(DDAD)


def lens_for(model: str, d) -> callable:
    def lens(camera):
        # the raw camera: K 4% longer and a little off-centre; P (the rectified camera) is the frames' own
        K = [camera.fx * 1.04, 0.0, camera.cx + 2.0, 0.0, camera.fy * 1.04, camera.cy - 1.5, 0.0, 0.0, 1.0]
        P = [camera.fx, 0.0, camera.cx, 0.0, 0.0, camera.fy, camera.cy, 0.0, 0.0, 0.0, 1.0, 0.0]
        return Lens.from_arrays(model, d, K, None, P, camera.width, camera.height)
    return lens


def undistorted_beforehand(samples, lens_of):
    """The frames as the raw camera saw them (distorted, JPEG round trip), undistorted with cv2.undistort."""
    import cv2
    from dataclasses import replace

    from gvdepth_core.inference.rectify import distort_image

    for sample in samples:
        lens = lens_of(sample.camera)
        raw = distort_image(sample.image, lens)
        raw = cv2.imdecode(cv2.imencode(".jpg", raw[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])[1], cv2.IMREAD_COLOR)
        K, P, d = (np.asarray(x, np.float64) for x in (lens.K, lens.P, lens.d))
        if lens.model == "equidistant":
            pinhole = cv2.fisheye.undistortImage(raw, K.reshape(3, 3), d, Knew=P.reshape(3, 3))
        else:
            pinhole = cv2.undistort(raw, K.reshape(3, 3), d, None, P.reshape(3, 3))
        yield replace(sample, image=np.ascontiguousarray(pinhole[..., ::-1]))


def replay(path, predictor, **options):
    from gvdepth_ros.bags.replay import Replay, ReplayOptions

    return Replay([path], predictor, ReplayOptions(**options)).run().summary()


def cell(summary, cue="fused"):
    return summary["metrics"][cue]["abs_rel"]


def main(argv: list[str] | None = None) -> int:
    from gvdepth_ros.bags.convert import robot_mounting, write_robot_bag, write_samples

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", help="default: the bundled model")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--json")
    parser.add_argument("--markdown")
    args = parser.parse_args(argv)
    if not SHARED.is_dir():
        print(f"needs {SHARED}", file=sys.stderr)
        return 2
    predictor = Predictor(args.checkpoint or bundled_checkpoint(), backend="onnxruntime", threads=args.threads)
    tmp = Path(tempfile.mkdtemp(prefix="robot_bags_"))
    results: dict = {"checkpoint": str(args.checkpoint or bundled_checkpoint()),
                     "inference_height": predictor.inference_height.describe(predictor.band), "sources": []}
    for name, kind, model, d, what in SOURCES:
        samples = list(frames_of(kind))
        plane = calibration_from_fits([fit_ground_plane(s.lidar_in_camera()) for s in samples])
        mounting = robot_mounting(plane.height_m, plane.pitch_rad)
        lens_of = lens_for(model, d)
        paths = {key: tmp / f"{kind}_{key}" for key in ("robot", "undistorted", "original")}
        started = time.perf_counter()
        write_robot_bag(samples, paths["robot"], lens_of=lens_of, image_format="jpeg", mounting=mounting)
        write_samples(undistorted_beforehand(samples, lens_of), paths["undistorted"], "mcap")
        write_samples(samples, paths["original"], "mcap")
        pose = {"height_m": plane.height_m, "pitch_rad": plane.pitch_rad}
        robot = replay(paths["robot"], predictor, ground_frame="base_footprint")
        robot_params = replay(paths["robot"], predictor, **pose)
        undistorted = replay(paths["undistorted"], predictor, **pose)
        original = replay(paths["original"], predictor, **pose)
        from gvdepth_core.calibrate import calibrate as calibrate_points
        from gvdepth_ros.bags.frames import BagSamples

        bag_samples = BagSamples(paths["robot"], ground_frame="base_footprint")
        calibration = calibrate_points((s.name, s.lidar_in_camera()) for s in bag_samples)
        vertical_diff = max(abs(a["vertical"]["abs_rel"] - b["vertical"]["abs_rel"])
                            for a, b in zip(robot["per_frame"], robot_params["per_frame"]))
        row = {"source": name, "lens": f"{model} {list(d)}", "stands_for": what, "frames": len(samples),
               "size": f"{samples[0].camera.width}x{samples[0].camera.height}",
               "robot": {"scored": robot["frames_scored"], "total": robot["frames_total"], "fused": cell(robot),
                         "read_errors": robot["read_errors"], "regions": robot["regions"]},
               "undistorted_beforehand": {"scored": undistorted["frames_scored"], "fused": cell(undistorted)},
               "original": {"scored": original["frames_scored"], "fused": cell(original)},
               "ratio_robot_to_undistorted": cell(robot) / cell(undistorted),
               "tf_vs_params_vertical_abs_rel_max_diff": vertical_diff,
               "mounting": {"height_m": plane.height_m, "pitch_deg": math.degrees(plane.pitch_rad)},
               "calibrate_lidar": {"height_m": calibration.height_m, "pitch_deg": calibration.pitch_deg,
                                   "height_error_cm": 100 * (calibration.height_m - plane.height_m),
                                   "pitch_error_deg": calibration.pitch_deg - math.degrees(plane.pitch_rad)},
               "seconds": time.perf_counter() - started}
        results["sources"].append(row)
        print(f"{name}: robot {cell(robot):.4f} ({robot['frames_scored']}/{robot['frames_total']}), undistorted "
              f"beforehand {cell(undistorted):.4f}, original {cell(original):.4f}; calibrate "
              f"{row['calibrate_lidar']['height_error_cm']:+.1f} cm {row['calibrate_lidar']['pitch_error_deg']:+.2f}°",
              flush=True)

    # the drive as JPEG against the drive raw; calibrate --no-lidar on it as a camera-only bag with /tf
    from gvdepth_core.data.kitti import KittiRaw

    drive = KittiRaw(DRIVE)
    held_out = FrameRange(drive, 90, 109)
    write_samples(held_out, tmp / "drive_raw", "mcap")
    write_samples(held_out, tmp / "drive_jpeg", "mcap", image_format="jpeg")
    pose = {"height_m": 1.65, "pitch_rad": 0.0}
    raw, jpeg = replay(tmp / "drive_raw", predictor, **pose), replay(tmp / "drive_jpeg", predictor, **pose)
    results["jpeg_drive"] = {"frames": "city drive 0005, frames 90-109", "raw": cell(raw), "jpeg": cell(jpeg),
                             "raw_scored": raw["frames_scored"], "jpeg_scored": jpeg["frames_scored"],
                             "frames_total": jpeg["frames_total"]}
    print(f"drive 90-109 raw {cell(raw):.4f} jpeg {cell(jpeg):.4f} ({jpeg['frames_scored']}/{jpeg['frames_total']})")

    track = drive.ego_motion()
    camera_only = tmp / "drive_camera_only"
    write_samples(drive, camera_only, "mcap", lidar=False, ego_motion=track,
                  camera_mount=np.linalg.inv(drive.camera_from_imu()), image_format="jpeg")
    from gvdepth_ros.bags.frames import BagSamples

    bag = BagSamples(camera_only, lidar=False)
    started = time.perf_counter()
    motion = calibrate_from_motion(bag, bag.ego_motion().at)
    lidar = calibration_from_fits([fit_ground_plane(s.lidar_in_camera()) for s in drive])
    results["no_lidar"] = {"frames": "city drive 0005, frames 0-109 (JPEG, /tf from OXTS)",
                           "no_lidar": {"height_m": motion.height_m, "pitch_deg": motion.pitch_deg,
                                        "frames_used": sum(f.ok for f in motion.frames), "frames": len(motion.frames)},
                           "lidar": {"height_m": lidar.height_m, "pitch_deg": lidar.pitch_deg},
                           "height_error_cm": 100 * (motion.height_m - lidar.height_m),
                           "pitch_error_deg": motion.pitch_deg - lidar.pitch_deg,
                           "seconds": time.perf_counter() - started}
    print(f"--no-lidar {motion.height_m:.3f} m {motion.pitch_deg:.2f}° against the LiDAR's {lidar.height_m:.3f} m "
          f"{lidar.pitch_deg:.2f}°")
    text = table(results)
    print(text)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(results, indent=2, default=float))
    if args.markdown:
        Path(args.markdown).write_text(text)
    return 0


def table(results) -> str:
    lines = [f"Bundled model at {results['inference_height']}; fused A.Rel on the LiDAR's pixels, none of these frames "
             "trained on.", "",
             "| frames | lens | robot bag (JPEG, lens, TF) | undistorted beforehand | ratio | original pinhole | "
             "calibrate (LiDAR) vs mounting | vertical cue, TF vs params |", "|---|---|---|---|---|---|---|---|"]
    for row in results["sources"]:
        c = row["calibrate_lidar"]
        lines.append(f"| {row['source']} ({row['frames']}, {row['size']}) | {row['stands_for']} | "
                     f"{row['robot']['fused']:.4f} ({row['robot']['scored']}/{row['robot']['total']}) | "
                     f"{row['undistorted_beforehand']['fused']:.4f} | {row['ratio_robot_to_undistorted']:.3f} | "
                     f"{row['original']['fused']:.4f} | {c['height_error_cm']:+.1f} cm, {c['pitch_error_deg']:+.2f}° | "
                     f"{row['tf_vs_params_vertical_abs_rel_max_diff']:.1e} |")
    j, n = results["jpeg_drive"], results["no_lidar"]
    lines += ["", f"{j['frames']}: raw {j['raw']:.4f} ({j['raw_scored']} scored), JPEG {j['jpeg']:.4f} "
                  f"({j['jpeg_scored']} of {j['frames_total']} scored): difference {j['jpeg'] - j['raw']:+.4f}.",
              "", f"calibrate --no-lidar, {n['frames']}: {n['no_lidar']['height_m']:.3f} m, "
                  f"{n['no_lidar']['pitch_deg']:.2f}° over {n['no_lidar']['frames_used']} of {n['no_lidar']['frames']} "
                  f"frames; the LiDAR calibration of the same frames {n['lidar']['height_m']:.3f} m, "
                  f"{n['lidar']['pitch_deg']:.2f}°: {n['height_error_cm']:+.1f} cm, {n['pitch_error_deg']:+.2f}° "
                  f"({n['seconds']:.0f} s)."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
