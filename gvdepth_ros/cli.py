"""``gvdepth``: one command with a subcommand per job. Each subcommand is a thin wrapper over a library call."""
from __future__ import annotations

import argparse
import importlib
import json
import platform
import sys
from pathlib import Path

from gvdepth_core.inference.resolution import InferenceHeight

from .sources import data_format_names, frame_range, open_dataset

#: rows of the KITTI frame `bench-model` times the model's own height at
KITTI_ROWS = 375

EXAMPLES = {
    "info": "gvdepth info",
    "bench-model": "gvdepth bench-model --json out/bench_model.json",
    "demo": "gvdepth demo --out out/demo",
    "replay": "gvdepth replay drive.mcap --checkpoint model.pt --params params/kitti.yaml --out out/replay  |  "
              "gvdepth replay drives/ --workers 2 --out out/fleet",
    "calibrate": "gvdepth calibrate kitti-object:../shared/data/kitti_object --write-params params/mine.yaml",
    "convert": "gvdepth convert kitti-object:../shared/data/kitti_object out/kitti.mcap",
    "train": "gvdepth train --config configs/smoke.yaml  |  gvdepth train --bag drive.mcap --params mine.yaml "
             "--frames 0:400 --steps 300",
    "adapt": "gvdepth adapt robot.mcap --params params/mine.yaml --out-dir out/adapt",
    "evaluate": "gvdepth evaluate --checkpoint out/train/last.pt --data kitti-object:../shared/data/kitti_object --out out/eval",
    "quantize": "gvdepth quantize out/train/last.pt  |  gvdepth quantize mine.pt --data robot.mcap --params mine.yaml",
    "average": "gvdepth average out/snapshots/step4100.pt out/snapshots/step4200.pt out/train/last.pt --out averaged.pt",
}

def _settings(args: argparse.Namespace):
    """The node's settings this command applies: defaults, then ``--params``, then each flag given (the flags of
    :data:`~gvdepth_ros.settings.TOOL_PARAMETERS` the command has)."""
    from .settings import TOOL_PARAMETERS, tool_settings

    return tool_settings(getattr(args, "params", None),
                         **{name: getattr(args, name) for name in TOOL_PARAMETERS if hasattr(args, name)})


def _inference_height(text: str) -> int:
    """--inference-height: validated as the node's parameter is (InferenceHeight's one rule)."""
    try:
        return InferenceHeight.parse(text).value
    except (TypeError, ValueError) as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _version(module: str) -> str:
    try:
        if module == "timm":  # needs the torchvision work-around
            from gvdepth_core.model.encoders import import_timm

            mod = import_timm()
        else:
            mod = importlib.import_module(module)
    except Exception as err:  # a broken optional install must not break `info`
        return f"not available ({type(err).__name__})"
    return str(getattr(mod, "__version__", "installed"))


def cmd_info(args: argparse.Namespace) -> int:
    import torch

    from gvdepth_core import __version__
    from gvdepth_core.model import BACKBONES

    print(f"gvdepth        {__version__}")
    print(f"python         {platform.python_version()} ({platform.machine()})")
    for name in ("torch", "timm", "onnxruntime", "onnx", "numpy", "cv2", "rosbags", "mcap"):
        print(f"{name:<14} {_version(name)}")
    print(f"torch threads  {torch.get_num_threads()} (interop {torch.get_num_interop_threads()}); "
          f"cuda {'available' if torch.cuda.is_available() else 'not available'}")
    try:
        import rclpy  # noqa: F401

        rclpy_state = "found"
    except Exception as err:
        rclpy_state = f"not found ({type(err).__name__}: {err})"
    print(f"rclpy          {rclpy_state}")
    from gvdepth_core.inference.checkpoint import bundled_checkpoint

    print(f"bundled model  {bundled_checkpoint() or 'none yet (an untrained model is used)'}")
    print("backbones:")
    for name, note in BACKBONES.items():
        print(f"  {name:<22} {note}")
    return 0


def _model_from_args(args: argparse.Namespace):
    from gvdepth_core.inference.predictor import PredictorSpec

    return PredictorSpec(checkpoint=args.checkpoint, backbone=args.backbone).load_model(
        warn=lambda message: print(f"note: {message}", file=sys.stderr))


def cmd_bench_model(args: argparse.Namespace) -> int:
    from gvdepth_core.evaluation.benchmark import format_table, run_model_benchmark
    from gvdepth_core.inference.predictor import PredictorSpec

    model = _model_from_args(args)
    if args.resolutions:
        resolutions = [tuple(int(v) for v in r.split("x")) for r in args.resolutions.split(",")]
    else:  # the height the node and evaluate would run it at (on a KITTI frame) first, then a low and a high one
        from gvdepth_core.inference.resolution import InferenceHeight

        preferred = InferenceHeight.parse(args.inference_height).rows(model.resolution, KITTI_ROWS)
        resolutions = list(dict.fromkeys([(preferred, round(preferred * 1242 / 375)), (96, 320), (384, 1280)]))
    backends = args.backends.split(",")
    calibration = None
    if "onnxruntime-int8" in backends:
        from gvdepth_core.inference.quantize import read_calibration

        checkpoint = PredictorSpec(checkpoint=args.checkpoint).resolved_checkpoint()
        if checkpoint is None:
            raise ValueError("onnxruntime-int8 is timed from a checkpoint's INT8 calibration: give --checkpoint")
        calibration = read_calibration(checkpoint)
    report = run_model_benchmark(model, resolutions=resolutions, calibration=calibration,
                                 backends=backends, runs=args.runs, threads=args.threads or 2,
                                 progress=lambda msg: print(f"  timing {msg}", file=sys.stderr))
    print(format_table(report))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(report, indent=2))
        print(f"wrote {args.json}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    import cv2

    from gvdepth_core.demo import kitti_like_camera, make_demo_frame
    from gvdepth_core.inference.predictor import PredictorSpec
    from gvdepth_core.evaluation.preview import side_by_side
    from gvdepth_core.inference.colour import colorize_depth

    camera = kitti_like_camera()
    frame = make_demo_frame(camera)
    predictor = PredictorSpec(checkpoint=args.checkpoint, backbone=args.backbone, backend=args.backend,
                              threads=args.threads or 2, inference_height=args.inference_height).build(
        warn=lambda message: print(f"note: {message}", file=sys.stderr))
    pred = predictor.predict(frame, camera, "rgb8")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    preview = side_by_side(frame[..., ::-1], colorize_depth(pred.depth), colorize_depth(pred.depth_focal),
                           colorize_depth(pred.depth_vertical))
    cv2.imwrite(str(out / "demo_preview.png"), preview)
    valid = pred.depth[~(pred.depth != pred.depth)]
    print(f"frame {camera.width}x{camera.height}, inference {pred.inference_ms:.0f} ms ({predictor.backend}), "
          f"depth {valid.min():.1f}-{valid.max():.1f} m over {valid.size} valid pixels")
    print(f"preview (image | fused | focal cue | vertical cue): {out / 'demo_preview.png'}")
    return 0


def _progress(total: int | None, unit: str):
    from tqdm import tqdm

    bar = tqdm(total=total, unit=unit, dynamic_ncols=True, file=sys.stderr)

    def update(count: int) -> None:
        bar.update(count - bar.n)
    return bar, update


def _lidar_to_camera(value: str | None):
    import numpy as np

    if not value:
        return None
    path = Path(value)
    if path.is_file():
        import yaml

        data = yaml.safe_load(path.read_text())
        matrix = np.asarray(data.get("lidar_to_camera", data) if isinstance(data, dict) else data, dtype=float)
    else:
        matrix = np.asarray([float(v) for v in value.replace(",", " ").split()], dtype=float)
    if matrix.size not in (12, 16):
        raise SystemExit(f"gvdepth: --lidar-to-camera needs 12 or 16 numbers (3x4 or 4x4), got {matrix.size}")
    out = np.eye(4)
    out[: matrix.size // 4] = matrix.reshape(-1, 4)
    return out


def _predictor_spec(args: argparse.Namespace, threads: int | None = None):
    from gvdepth_core.inference.predictor import PredictorSpec

    if args.checkpoint and not Path(args.checkpoint).is_file():  # before the fleet starts, not in each worker
        raise FileNotFoundError(f"checkpoint not found: {args.checkpoint}")
    return PredictorSpec(checkpoint=args.checkpoint, backbone=args.backbone, backend=args.backend,
                         threads=threads if threads is not None else args.threads,
                         inference_height=args.inference_height, max_depth_m=args.max_depth)


def _worker_threads(args: argparse.Namespace) -> int:
    """--threads, else 2 in-process (the best single-process setting here) and the cores shared out on Ray."""
    import os

    if getattr(args, "threads", None):  # calibrate runs no network
        return args.threads
    if args.workers == 1 and not args.ray_address:
        return 2
    return max(1, (os.cpu_count() or 1) // args.workers) if not args.ray_address else 1


def _run_fleet(args: argparse.Namespace, job, sources: list[str], store_dir: str | None):
    """Plan, run with one progress bar over the fleet's frames, and say which sources failed. Returns the
    FleetRun (``interrupted`` after Ctrl-C, with the finished shards)."""
    from tqdm import tqdm

    from gvdepth_core.fleet import FleetInterrupted, ShardStore, plan_fleet, run_fleet

    if args.workers < 1:
        raise ValueError(f"--workers must be at least 1, got {args.workers}")
    store = ShardStore(store_dir, job, resume=bool(args.resume)) if store_dir else None
    plan = plan_fleet(job, sources, args.shard_frames)
    if not plan[0]:  # nothing can run: the reasons are the error
        raise ValueError("; ".join(f"{source}: {why}" for source, why in plan[1]))
    bar = tqdm(total=sum(s.frames for s in plan[0]), unit="frame", dynamic_ncols=True, file=sys.stderr)

    def progress(done: int, rates: dict[str, float]) -> None:
        bar.update(done - bar.n)
        if rates:
            bar.set_postfix_str(", ".join(f"pid {w}: {r:.1f} f/s" for w, r in sorted(rates.items())), refresh=False)
    try:
        run = run_fleet(job, sources, workers=args.workers, ray_address=args.ray_address,
                        threads_per_worker=_worker_threads(args), shard_frames=args.shard_frames, store=store,
                        progress=progress, plan=plan)
    except FleetInterrupted as stop:
        run = stop.run
    finally:
        bar.close()
    for source, why in run.failed_sources:
        print(f"gvdepth {args.command}: {source}: {why}", file=sys.stderr)
    for result in run.results:
        if not result.ok:
            print(f"gvdepth {args.command}: {result.shard.label}: {result.error}", file=sys.stderr)
    if run.interrupted:
        kept = sum(r.ok for r in run.results)
        print(f"gvdepth {args.command}: interrupted; {kept} finished shard{'s' if kept != 1 else ''} "
              + (f"kept in {store_dir}: rerun with --resume {store_dir}" if store_dir else "(give --out or --resume "
                 "to keep them)") + "; the report below covers them only", file=sys.stderr)
    return run


def _store_dir(args: argparse.Namespace) -> str | None:
    """Where finished shards are kept: --resume's folder, else <--out>/shards (for a later --resume)."""
    return args.resume or (str(Path(args.out) / "shards") if getattr(args, "out", None) else None)


def _exit_code(run, frames_scored: int) -> int:
    """0: every source ran and frames were scored; 1: some failed or none was scored; 2: nothing ran; 130: Ctrl-C."""
    if run.interrupted:
        return 130
    if not run.results:
        return 2
    failed = run.failed_sources or any(not r.ok for r in run.results)
    return 0 if frames_scored and not failed else 1


def cmd_replay(args: argparse.Namespace) -> int:
    from gvdepth_core.evaluation.scoring import format_report
    from gvdepth_ros.bags.replay import ReplayOptions, write_replay_reports
    from gvdepth_ros.fleet import ReplayJob, output_bag_paths

    from .sources import expand_sources

    options = ReplayOptions.from_settings(
        _settings(args), image_topic=args.image_topic, camera_info_topic=args.camera_info_topic,
        lidar_topic=args.lidar_topic, odom_topic=args.odom_topic, lidar_to_camera=_lidar_to_camera(args.lidar_to_camera),
        garg_crop=args.garg_crop, min_depth_m=args.min_depth, max_depth_m=args.max_depth)
    sources = expand_sources(args.bags, bags_only=True)
    outputs = output_bag_paths(sources, args.write_bag) if args.write_bag else {}
    taken = [o for o in outputs.values() if Path(o).exists()]
    if taken:
        raise FileExistsError(f"--write-bag: {', '.join(taken)} exists; remove it or choose another output")
    job = ReplayJob(_predictor_spec(args, _worker_threads(args)), options, outputs)
    run = _run_fleet(args, job, sources, _store_dir(args))
    written = job.join_output_bags(run) if outputs and not run.interrupted else {}
    summary, frames, board = job.merge(run)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(summary, indent=2, default=float))
    paths = write_replay_reports(summary, frames, board, args.out) if args.out else {}
    if args.brief:
        print("\n".join(brief_replay_report(summary, sources, paths, written)))
    else:
        if paths:
            print("\n".join(f"{k}: {v}" for k, v in paths.items()))
        print(format_report(summary, "GVDepth replay report"))
        for source, output in written.items():
            print(f"output bag: {output}" + (f" (from {source})" if len(outputs) > 1 else ""))
    print(run.summary_line())
    return _exit_code(run, summary["frames_scored"])


def brief_replay_report(summary: dict, sources: list[str], paths: dict, written: dict) -> list[str]:
    """A replay in a few lines (``--brief``, what ``make demo`` ends with): what ran, the headline numbers, where
    the report, plots and output bag are, and the next command to try."""
    fused = summary["metrics"].get("fused", {})
    regions, scan, video = summary.get("regions") or {}, summary.get("scan") or {}, summary.get("video") or {}
    region = lambda name: (regions.get(name) or {}).get("fused", {}).get("abs_rel", float("nan"))  # noqa: E731
    lines = [f"GVDepth replay of {', '.join(sources)}: {summary['frames_total']} frames, {summary['frames_scored']} "
             f"scored against the LiDAR" + (f", {summary['frames_total'] - summary['frames_scored']} skipped (see the "
                                            "report)" if summary['frames_total'] > summary['frames_scored'] else "")]
    if fused:
        lines.append(f"fused depth: A.Rel {fused['abs_rel']:.3f}, RMS {fused['rmse']:.2f} m, δ1 {fused['a1']:.3f}; "
                     f"ground {region('ground'):.3f}, obstacles {region('obstacles'):.3f}, near obstacles "
                     f"{region('near_obstacles'):.3f}")
    extra = []
    if scan:
        extra.append(f"obstacle scan {scan['missed_share']:.0%} missed, {scan['phantom_share']:.0%} phantom bearings")
    if "tae" in video:
        extra.append(f"TAE {video['tae']:.3f}")
    if extra:
        lines.append("; ".join(extra))
    if paths:
        lines.append(f"report: {paths['report']} (every table), plots: {Path(paths['report']).parent}/*.png")
    lines += [f"output bag: {output} (open its .mcap in Foxglove)" for output in written.values()]
    lines.append("next: gvdepth replay YOUR_BAG --params params/template.yaml --out out/mine (docs/bag_tools.md)")
    return lines


def calibrate_without_lidar(args: argparse.Namespace, params: dict):
    """``calibrate --no-lidar``: the ground plane from each source's ego-motion and images, in this process (a frame
    is paired with a later one, which a fleet's shards would part)."""
    from gvdepth_core.calibrate import calibrate_from_motion, calibration_from_fits
    from gvdepth_core.geometry.poses import EgoMotionError

    from .bags.frames import BagError
    from .sources import expand_sources, frame_range, open_dataset

    if args.workers != 1 or args.ray_address:
        raise SystemExit("gvdepth calibrate --no-lidar runs in one process (each frame is paired with a later one): "
                         "leave out --workers and --ray-address")
    fits, skipped = [], []
    for source in expand_sources(args.source):
        try:
            dataset = open_dataset(source, params, lidar=False, odom_topic=args.odom_topic)
            track = dataset.ego_motion() if hasattr(dataset, "ego_motion") else None
        except (BagError, EgoMotionError, ValueError) as err:
            raise SystemExit(f"gvdepth calibrate --no-lidar: {source}: {err}") from err
        if track is None:
            raise SystemExit(f"gvdepth calibrate --no-lidar: {source} has no ego-motion: no /tf (a TF chain from odom "
                             "or map down to the camera's frame) and no --odom-topic (nav_msgs/Odometry with /tf_static "
                             "from its child frame to the camera); without a LiDAR the plane's scale comes from it")
        frames = frame_range(dataset, args.frames)
        bar, update = _progress(len(frames), "frame")
        try:
            calibration = calibrate_from_motion(frames, track.at, progress=update)
        except ValueError as err:
            raise SystemExit(f"gvdepth calibrate --no-lidar: {source}: {err}") from err
        finally:
            bar.close()
        fits += calibration.frames
        skipped += [{"bag": source, "name": n, "reason": why} for n, why in getattr(dataset, "skipped", ())]
    result = calibration_from_fits(fits)
    return result, {**result.to_json(), "method": "ego-motion", "skipped": skipped, "sources": []}


def cmd_calibrate(args: argparse.Namespace) -> int:
    from gvdepth_ros.fleet import CalibrateJob

    from .sources import expand_sources

    from .settings import camera_values

    run = None
    if args.no_lidar:
        result, report = calibrate_without_lidar(args, camera_values(_settings(args)))
    else:
        if args.odom_topic:
            raise SystemExit("gvdepth calibrate: --odom-topic is for --no-lidar (the LiDAR calibration needs no motion)")
        job = CalibrateJob(params=camera_values(_settings(args)), frames=args.frames, max_depth_m=args.max_depth,
                           inlier_m=args.inlier)
        run = _run_fleet(args, job, expand_sources(args.source), _store_dir(args))
        if not run.results:
            return _exit_code(run, 0)
        result, report = job.merge(run)
    for skipped in report["skipped"]:  # a bag's frames without CameraInfo, LiDAR or TF
        print(f"  {skipped['bag']} {skipped['name']}: skipped ({skipped['reason']})")
    print(f"camera height {result.height_m:.3f} m, pitch {result.pitch_rad:.5f} rad ({result.pitch_deg:.3f}°) "
          f"over {report['frames_used']} of {len(result.frames)} frames")
    print(f"pitch sign: {report['pitch_convention']}")
    if report.get("tf"):
        tf = report["tf"]
        print(f"the robot's TF (ground frame -> camera): h {tf['tf_height_m']:.3f} m, pitch "
              f"{tf['tf_pitch_rad']:.5f} rad; the fit differs by {tf['height_difference_m'] * 100:+.1f} cm, "
              f"{tf['pitch_difference_deg']:+.2f}°")
    for f in result.frames:
        print(f"  {f.name}: h {f.height_m:.3f} m, pitch {f.pitch_rad:.4f} rad, {f.inliers} inliers"
              + ("" if f.ok else f" ({f.status})"))
    if len(report["sources"]) > 1:
        import math

        for row in report["sources"]:
            print(f"  source {row['source']}: h {row['height_m']:.3f} m, pitch {math.degrees(row['pitch_rad']):.2f}° "
                  f"over {row['frames_scored']} of {row['frames_total']} frames" + (f" (failed: {row['error']})" if row["error"] else ""))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(report, indent=2))
    if args.histogram:
        print(f"histogram: {result.histogram(args.histogram)}")
    if args.write_params:
        Path(args.write_params).parent.mkdir(parents=True, exist_ok=True)
        from gvdepth_core.calibrate import PITCH_CONVENTION

        from .settings import params_file_text

        how = "the ground plane from the camera's ego-motion (--no-lidar)" if args.no_lidar else "LiDAR ground points"
        Path(args.write_params).write_text(params_file_text(
            {"camera_height": round(result.height_m, 4), "camera_pitch": round(result.pitch_rad, 6)},
            (f"From `gvdepth calibrate`, {how}: median of {sum(f.ok for f in result.frames)} frames.", PITCH_CONVENTION)))
        print(f"params: {args.write_params}")
    if run is None:
        return 0 if report["frames_used"] else 1
    print(run.summary_line())
    return _exit_code(run, report["frames_used"])


def cmd_train(args: argparse.Namespace) -> int:
    import gvdepth_ros.bags  # noqa: F401  (registers the bag format: configs may name bags)
    from gvdepth_core.training import TrainConfig, bundled_recipe, finetune_config, resumed_config, train

    if not args.config and not args.bag and not args.resume:
        raise SystemExit("gvdepth train: give --config, --resume, or --bag (fine-tune the bundled model on your own bag)")
    if args.config:
        cfg = TrainConfig.load(args.config)
    elif args.resume and not args.bag:
        cfg = resumed_config(args.resume)
    else:
        cfg = bundled_recipe()
    if args.bag:
        cfg = finetune_config(cfg, bag_spec(args.bag, _settings(args), args.frames))
    if args.init:
        if args.resume:
            raise SystemExit("--init starts a new schedule from a checkpoint's weights; --resume continues one: pick one")
        cfg.init = args.init
    if args.steps:
        cfg.steps = args.steps
    if args.out_dir:
        cfg.out_dir = args.out_dir
    if args.keep_every is not None:
        if args.keep_every < 0:
            raise SystemExit("--keep-every must be 0 (keep none) or a number of steps")
        cfg.keep_every = args.keep_every
    if args.threads is not None:
        if args.threads < 1:
            raise SystemExit("--threads must be 1 or more")
        cfg.threads = args.threads
    if args.for_minutes is not None and args.for_minutes <= 0:
        raise SystemExit("--for-minutes must be positive")
    result = train(cfg, resume=args.resume, stop_at_step=args.until_step,
                   stop_after_s=None if args.for_minutes is None else 60.0 * args.for_minutes)
    if result.step < cfg.steps:
        print(f"stopped at step {result.step} of {cfg.steps}: continue with gvdepth train --resume {result.checkpoint}")
    print(f"checkpoint: {result.checkpoint} (step {result.step}; last losses "
          + ", ".join(f"{k} {v:.3f}" for k, v in result.last_losses.items()) + ")")
    return 0


def cmd_adapt(args: argparse.Namespace) -> int:
    """Adapt the bundled model to a camera-only bag (view synthesis with the bag's ego-motion), report on its later
    frames."""
    import gvdepth_ros.bags  # noqa: F401  (registers the bag format)
    from gvdepth_core.adapt import AdaptError, adapt
    from gvdepth_core.geometry.poses import EgoMotionError
    from gvdepth_core.training import build_dataset

    from .bags.egomotion import TF_TOPIC
    from .bags.frames import BagError

    from .bags.frames import stereo_partner

    spec = {**bag_spec(args.bags, _settings(args), args.frames), "lidar": False, "odom_topic": args.odom_topic,
            "image_topic": args.image_topic, "camera_info_topic": args.camera_info_topic}
    try:
        frames = build_dataset(spec)
        track = frames.ego_motion()
        reader = getattr(frames, "dataset", frames)
        right = None
        if not args.no_stereo:  # a right camera where the bag has one: named, or the image topic whose CameraInfo pairs
            right = args.right_image_topic or stereo_partner(reader.paths, reader.topics, reader.image_topic,
                                                             reader.info_topic)
        if right:
            spec.update(right_image_topic=right, right_camera_info_topic=args.right_camera_info_topic)
            build_dataset(spec)  # the pair checked before any training
            print(f"stereo: {right} as the right camera (SGM labels and left-right view synthesis; chosen by A.Rel "
                  "against SGM depth on the held-out frames)")
    except (BagError, EgoMotionError) as err:
        raise SystemExit(f"gvdepth adapt: {err}") from err
    if track is None:
        topics = ", ".join(sorted(getattr(getattr(frames, "dataset", frames), "topics", {}))) or "none"
        raise SystemExit(f"gvdepth adapt: {', '.join(args.bags)} has no ego-motion: no {TF_TOPIC} (a TF chain from "
                         "odom or map down to the camera's frame) and no --odom-topic (nav_msgs/Odometry with /tf_static "
                         f"from its child frame to the camera); its topics: {topics}")
    from .bags.frames import TYPES

    topics = getattr(getattr(frames, "dataset", frames), "topics", {})
    with_lidar = any(t.replace("/msg/", "/") == TYPES["lidar"].replace("/msg/", "/") for t in topics.values())
    try:
        result = adapt(spec, len(frames), args.out_dir, steps=args.steps, share=args.adapt_share,
                       lidar={**spec, "lidar": True} if with_lidar else None, stereo=bool(right))
    except AdaptError as err:
        raise SystemExit(f"gvdepth adapt: {err}") from err
    report = result.report
    before, after = report["before"], report["after"]
    nan = float("nan")
    print(f"held-out frames {report['report_frames'][0]}-{report['report_frames'][1]}, input -> "
          + ("kept input" if report["kept_input"] else f"step {report['chosen_step']}") + ": "
          f"photometric {before.get('photometric') or nan:.4f} -> {after.get('photometric') or nan:.4f}, "
          f"TAE {before.get('tae') or nan:.4f} -> {after.get('tae') or nan:.4f}, "
          f"ground {before.get('ground') or nan:.4f} -> {after.get('ground') or nan:.4f}"
          + (f", stereo A.Rel {before['stereo']:.4f} -> {after['stereo']:.4f}" if before.get("stereo") is not None else ""))
    for part, values in (report.get("lidar") or {}).items():
        print(f"  LiDAR, {part} frames: fused A.Rel {values['before']['abs_rel']:.4f} -> {values['after']['abs_rel']:.4f}")
    print(f"card: {result.card}")
    if report["kept_input"]:
        why = report["history"][-1]["why"] if report["history"] else "no step was scored"
        print(f"gvdepth adapt: no step beat the input model on the held-out frames (last: {why}); the input model is "
              "kept and no model.pt was written", file=sys.stderr)
        return 1
    print(f"model: {result.checkpoint}")
    return 0


def bag_spec(bags: list[str], settings, frames: str | None) -> dict:
    """The training-config data entry of ``bags``, with the camera settings (h, θ, intrinsics source) the node
    would use (a params file from `gvdepth calibrate --write-params`, or flags)."""
    from gvdepth_core.data.base import parse_frame_range

    spec = {"format": "bag", "paths": list(bags), "height_m": settings.camera_height, "pitch_rad": settings.camera_pitch,
            "use_projection": settings.use_projection_matrix,
            **({"rectified_input": True} if settings.rectified_input else {}),
            **({"ground_frame": settings.ground_frame} if settings.ground_frame else {})}
    if frames:
        spec["frames"] = list(parse_frame_range(frames))
    return spec


def cmd_evaluate(args: argparse.Namespace) -> int:
    from gvdepth_core.evaluation.evaluate import write_evaluation
    from gvdepth_core.evaluation.scoring import format_report
    from gvdepth_ros.fleet import EvaluateJob

    from .sources import expand_sources

    sources = expand_sources(args.data)
    from .settings import camera_values

    job = EvaluateJob(params=camera_values(_settings(args)), frames=args.frames,
                      predictor=_predictor_spec(args, _worker_threads(args)), garg_crop=args.garg_crop)
    run = _run_fleet(args, job, sources, _store_dir(args))
    summary, board = job.merge(run)
    title = f"GVDepth on {sources[0]}" if len(sources) == 1 else f"GVDepth on {len(sources)} sources"
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(summary, indent=2, default=float))
    if args.out:
        print("\n".join(f"{k}: {v}" for k, v in write_evaluation(summary, board, args.out, title).items()))
    print(format_report(summary, title))
    print(run.summary_line())
    return _exit_code(run, summary["frames_scored"])


def cmd_quantize(args: argparse.Namespace) -> int:
    from gvdepth_core.inference.checkpoint import bundled_checkpoint
    from gvdepth_core.inference.quantize import calibrate, spread_frames
    from gvdepth_core.training.data import training_frames

    checkpoint = args.checkpoint or bundled_checkpoint()
    if checkpoint is None or not Path(checkpoint).is_file():
        raise FileNotFoundError(f"no checkpoint {args.checkpoint or '(bundled)'} to quantize")
    if args.data:
        from .settings import camera_values

        params = camera_values(_settings(args))
        samples, described = spread_frames([open_dataset(s, params) for s in args.data], args.count, args.data)
    else:
        samples, described = training_frames(checkpoint, args.count)
    print(f"calibrating on {len(samples)} frames: {', '.join(described)}", file=sys.stderr)
    out = calibrate(checkpoint, samples, rows=args.rows, described=described, out=args.out)
    print(f"wrote {out} (use it with --backend onnxruntime-int8, or the node's backend: onnxruntime-int8)")
    return 0


def cmd_average(args: argparse.Namespace) -> int:
    from gvdepth_core.training.averaging import write_average

    out = write_average(args.checkpoints, args.out, half=not args.fp32)
    print(f"wrote {out}: the mean of {len(args.checkpoints)} checkpoints' weights (evaluate it, then gvdepth quantize "
          "it for the INT8 backend)")
    return 0


def cmd_make_sample_bag(args: argparse.Namespace) -> int:
    from gvdepth_ros.bags.sample import write_sample_bag

    print(f"wrote {write_sample_bag(args.output, frames=args.frames)}")
    return 0


def cmd_convert(args: argparse.Namespace) -> int:
    from gvdepth_ros.bags.convert import write_samples

    import numpy as np

    dataset = frame_range(open_dataset(args.source, right=args.stereo), args.frames)
    track, mount = None, None
    if args.tf:
        track = dataset.ego_motion()
        if track is None:
            raise SystemExit(f"gvdepth convert --tf: {args.source} records no ego-motion (KITTI raw needs oxts/)")
        reader = getattr(dataset, "dataset", dataset)  # a frame range's reader
        if hasattr(reader, "camera_from_imu"):
            mount = np.linalg.inv(reader.camera_from_imu())
    bar, update = _progress(len(dataset), "frame")
    count = write_samples(dataset, args.output, args.storage, progress=update,
                          pitch_change=getattr(dataset, "pitch_change", None), lidar=not args.no_lidar,
                          ego_motion=track, camera_mount=mount, image_format=args.image_format)
    bar.close()
    print(f"wrote {count} frames to {args.output} ({args.storage})")
    return 0


# ---- option groups, each built once and shared by the commands that take it ----------------------------
def model_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoint", help="GVDepth checkpoint (default: the bundled model, else an untrained one)")
    p.add_argument("--backbone", default="tf_efficientnet_lite0", help="backbone of the untrained model (default: %(default)s)")
    p.add_argument("--threads", type=int, help="intra-op threads per worker (default: 2; with --workers N on a "
                                               "local cluster, the cores shared out; on --ray-address, 1)")


def fleet_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workers", type=int, default=1,
                   help="workers (default 1: in this process, without Ray); N > 1 runs on a local Ray cluster")
    p.add_argument("--ray-address", help="run on this Ray cluster (an address, or auto) instead of a local one")
    p.add_argument("--shard-frames", type=int, default=64,
                   help="split each source into shards of at most this many frames (default: %(default)s)")
    p.add_argument("--resume", metavar="DIR", help="keep finished shards here and skip those already kept (keyed "
                                                  "by the source's content, the model and the settings)")


def frames_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--frames", metavar="FIRST:LAST", help="only frames FIRST..LAST (inclusive, in time order; "
                                                         "LAST may be left out), e.g. the later part of a drive")


def node_options(p: argparse.ArgumentParser, names: tuple[str, ...]) -> None:
    """Node parameters as flags of the same names, described as the node documents them; each overrides --params."""
    from .settings import SPECS

    for name in names:
        spec = SPECS[name]
        flag = "--" + name.replace("_", "-")
        if spec.kind is bool:
            p.add_argument(flag, action=argparse.BooleanOptionalAction, default=None,
                           help=f"{spec.description} (node default: {spec.default})")
        else:
            default = f"{spec.default:g}" if isinstance(spec.default, float) else repr(spec.default)
            p.add_argument(flag, type=spec.kind, metavar=spec.kind.__name__.upper(),
                           help=f"{spec.description.replace('%', '%%')} (node default: {default})")


def camera_options(p: argparse.ArgumentParser, odometry: bool = False) -> None:
    from .settings import CAMERA_PARAMETERS

    group = p.add_argument_group("camera settings (the node's parameters: a params file, then flags, win in "
                                 "that order over the node's defaults)")
    group.add_argument("--params", help="node params YAML (e.g. from `gvdepth calibrate --write-params`)")
    node_options(group, CAMERA_PARAMETERS)
    if odometry:
        node_options(group, ("odometry_timeout", "odometry_rest_pitch", "odometry_rest_from_first",
                             "odometry_max_pitch_change", "sync_slop"))


def height_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--inference-height", type=_inference_height, default=InferenceHeight.MODEL,
                   help="network input rows: -1 = the model's recommended height (default), 0 = native size, "
                        "else at least 32")


def inference_options(p: argparse.ArgumentParser) -> None:
    from gvdepth_core.inference.predictor import BACKENDS

    from .settings import SPECS

    p.add_argument("--backend", default=SPECS["backend"].default, choices=BACKENDS,
                   help="as the node's `backend` (default: %(default)s; onnxruntime-int8 runs from the checkpoint's "
                        "INT8 calibration, `gvdepth quantize`, and is fp32 onnxruntime for a checkpoint without one)")
    height_option(p)


def scoring_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--garg-crop", action="store_true", help="score inside the Garg crop only")
    p.add_argument("--max-depth", type=float, default=80.0, help="score GT up to this depth (m; default: %(default)s)")


def build_parser() -> argparse.ArgumentParser:
    from . import settings

    parser = argparse.ArgumentParser(prog="gvdepth", description="GVDepth: metric monocular depth for ground vehicles.",
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="examples:\n" + "\n".join(f"  {e}" for e in EXAMPLES.values()))
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("info", help="versions, threads, rclpy, available backbones", epilog=f"example: {EXAMPLES['info']}")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("bench-model", help="model speed: eager / TorchScript / compile / onnxruntime",
                       epilog=f"example: {EXAMPLES['bench-model']}")
    model_options(p)
    p.add_argument("--resolutions", help="HxW list (default: the model's recommended height at KITTI's aspect "
                                         "ratio, 96x320, 384x1280)")
    p.add_argument("--backends", default="eager,torchscript,onnxruntime",
                   help="comma list of eager, torchscript, compile, onnxruntime, onnxruntime-int8 (the checkpoint's "
                        "INT8 calibration) (default: %(default)s)")
    p.add_argument("--runs", type=int, default=10, help="timed runs per case (default: %(default)s)")
    height_option(p)
    p.add_argument("--json", help="write the report as JSON here")
    p.set_defaults(func=cmd_bench_model)

    p = sub.add_parser("demo", help="predict depth on a generated frame and write a coloured preview",
                       epilog=f"example: {EXAMPLES['demo']}")
    model_options(p)
    inference_options(p)
    p.add_argument("--out", default="out/demo", help="output folder (default: %(default)s)")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("replay", help="run GVDepth over bags and score it against their LiDAR",
                       epilog=f"example: {EXAMPLES['replay']}")
    model_options(p)
    p.add_argument("bags", nargs="+", help="rosbag1 .bag, rosbag2 folder (sqlite3 or MCAP), bare .mcap files, "
                                           "folders of bags, or globs; each bag is its own source")
    fleet_options(p)
    p.add_argument("--image-topic")
    p.add_argument("--camera-info-topic")
    p.add_argument("--lidar-topic", help="sensor_msgs/PointCloud2 (auto-detected when the bag has one)")
    p.add_argument("--odom-topic", help="nav_msgs/Odometry for per-frame pitch (camera_pitch + change from the first)")
    p.add_argument("--lidar-to-camera", help="4x4 or 3x4 matrix (numbers, or a YAML file) instead of /tf_static")
    camera_options(p, odometry=True)
    inference_options(p)
    scoring_options(p)
    p.add_argument("--min-depth", type=float, default=1e-3, help="score GT from this depth (m; default: %(default)s)")
    p.add_argument("--out", help="folder for report.md, metrics.json, frames.csv, plots and shards/ (finished shards, "
                                 "for --resume)")
    p.add_argument("--json", help="write metrics.json alone here")
    p.add_argument("--brief", action="store_true", help="print a few lines (the headline numbers and where the "
                                                          "outputs are) instead of the whole report")
    p.add_argument("--write-bag", help="rosbag2 MCAP with the inputs and GVDepth's outputs (several bags: a folder "
                                       "with one output bag per input bag)")
    node_options(p, ("depth_max_relative_uncertainty",))  # the output bag's depth; scoring stays ungated
    node_options(p, settings.TEMPORAL_PARAMETERS)  # what the output bag's depth is, and what is scored beside single frames
    node_options(p, ("scan_min_height", "scan_max_height", "scan_angle_increment", "scan_range_min", "scan_range_max",
                     "scan_frame_id"))  # the output bag's obstacle scan and its score
    p.set_defaults(func=cmd_replay)

    def dataset_command(name: str, help: str, many: bool = False) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help, epilog=f"example: {EXAMPLES[name]}")
        p.add_argument("source", nargs="+" if many else None,
                       help=f"FORMAT:PATH ({', '.join(data_format_names())}) or a recognisable folder or bag"
                            + ("; several, folders of bags and globs too" if many else ""))
        frames_option(p)
        if many:
            fleet_options(p)
        return p

    p = dataset_command("calibrate", "camera height and pitch from LiDAR ground points", many=True)
    p.add_argument("--max-depth", type=float, default=20.0, help="ground candidates nearer than this (m)")
    p.add_argument("--inlier", type=float, default=0.02,
                   help="RANSAC inlier band (m), about the LiDAR's range noise")
    p.add_argument("--json", help="write the result (height_m, pitch_rad, pitch_deg, per_frame) here")
    p.add_argument("--histogram", help="PNG histogram of per-frame height and pitch")
    p.add_argument("--write-params", help="node params YAML with camera_height and camera_pitch")
    p.add_argument("--no-lidar", action="store_true",
                   help="without a LiDAR: the ground plane from the camera's ego-motion (/tf, or --odom-topic): dense "
                        "optical flow of the road ahead between frames >= 0.6 m apart, the relative pose from the "
                        "images and its length from the ego-motion")
    p.add_argument("--odom-topic", help="with --no-lidar: nav_msgs/Odometry for the ego-motion (default: the bag's /tf)")
    camera_options(p)
    p.set_defaults(func=cmd_calibrate)

    p = dataset_command("convert", "a dataset to a bag (Image, CameraInfo, PointCloud2, /tf_static)")
    p.add_argument("output", help="output bag (a folder for rosbag2, a .bag file for rosbag1)")
    p.add_argument("--storage", default="mcap", choices=("mcap", "sqlite3", "rosbag1"))
    p.add_argument("--no-lidar", action="store_true", help="leave the LiDAR out: a camera-only bag")
    p.add_argument("--image-format", default="raw", choices=("raw", "jpeg", "png"),
                   help="raw: sensor_msgs/Image; jpeg or png: sensor_msgs/CompressedImage on <image topic>/compressed, "
                        "as image_transport's compressed plugin records them (default: %(default)s)")
    p.add_argument("--tf", action="store_true", help="write the dataset's ego-motion (KITTI raw: OXTS) as /tf "
                                                     "odom -> base_link, with base_link -> camera on /tf_static")
    p.add_argument("--stereo", action="store_true", help="write the right camera of the rectified pair too (KITTI raw: "
                                                         "image_03) on /camera_right/image_raw with its CameraInfo")
    p.set_defaults(func=cmd_convert)

    p = sub.add_parser("train", help="train a model from a YAML config", epilog=f"example: {EXAMPLES['train']}")
    p.add_argument("--config", help="training config YAML (see configs/)")
    p.add_argument("--bag", nargs="+", help="fine-tune the bundled model on these bags (LiDAR as GT), with the "
                                            "bundled recipe's settings (or --config's) and its synthetic mix")
    camera_options(p)
    p.add_argument("--frames", metavar="FIRST:LAST", help="with --bag: train on these frames only (keep later ones "
                                                          "for replay)")
    p.add_argument("--resume", help="continue the run this checkpoint's state stopped (weights, optimizer, schedule, "
                                    "random state and data order, exactly); alone, with the run's own config")
    p.add_argument("--for-minutes", type=float, metavar="M", help="stop this session after M minutes, its state "
                                                                 "saved for --resume")
    p.add_argument("--until-step", type=int, metavar="N", help="stop this session at step N of the schedule, its "
                                                               "state saved for --resume")
    p.add_argument("--init", help="fine-tune: weights only from this checkpoint, a new optimizer and schedule "
                                  "(the config's model section overrides the checkpoint's where it names a key)")
    p.add_argument("--steps", type=int, help="override the config's steps")
    p.add_argument("--out-dir", help="override the config's out_dir")
    p.add_argument("--keep-every", type=int, metavar="N", help="also keep the weights every N steps as "
                                                                "OUT_DIR/stepNNNNNN.pt, for gvdepth average (a resumed "
                                                                "run may turn it on)")
    p.add_argument("--threads", type=int, metavar="N", help="torch threads for this session (default: the config's; a "
                                                             "resumed run may change it)")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("adapt", help="adapt the bundled model to a camera-only bag (no LiDAR: view synthesis with the "
                                     "bag's ego-motion)", epilog=f"example: {EXAMPLES['adapt']}")
    p.add_argument("bags", nargs="+", help="bags with Image + CameraInfo and ego-motion (/tf with /tf_static, or "
                                           "--odom-topic); read as one recording")
    camera_options(p)
    p.add_argument("--out-dir", default="out/adapt", help="where last.pt, MODEL_CARD.md and adapt.json go "
                                                          "(default: %(default)s)")
    p.add_argument("--odom-topic", help="nav_msgs/Odometry for the ego-motion (default: the bag's /tf)")
    p.add_argument("--image-topic")
    p.add_argument("--camera-info-topic")
    p.add_argument("--right-image-topic", help="the right camera of a rectified stereo pair (default: the bag's other "
                                               "image topic whose CameraInfo's P makes a pair with the image topic's)")
    p.add_argument("--right-camera-info-topic", help="its CameraInfo (default: the one beside it)")
    p.add_argument("--no-stereo", action="store_true", help="leave a right camera out")
    p.add_argument("--frames", metavar="FIRST:LAST", help="use these frames only")
    p.add_argument("--steps", type=int, help="adaptation steps (default: 6 per frame adapted on, 60 to 400; ~3 s each "
                                              "here); the run stops early once the held-out frames stop improving")
    p.add_argument("--adapt-share", type=float, default=0.8, help="the first share of the frames adapted on; the rest "
                                                                   "is held out to choose on (default: %(default)s)")
    p.set_defaults(func=cmd_adapt)

    p = sub.add_parser("evaluate", help="score a checkpoint on a dataset", epilog=f"example: {EXAMPLES['evaluate']}")
    model_options(p)
    p.add_argument("--data", required=True, nargs="+",
                   help=f"FORMAT:PATH ({', '.join(data_format_names())}; synthetic:PRESET[:COUNT]), a recognisable "
                        "folder or bag; several, folders of bags and globs too")
    fleet_options(p)
    camera_options(p)
    frames_option(p)
    inference_options(p)
    scoring_options(p)
    p.add_argument("--json", help="write metrics.json here")
    p.add_argument("--out", help="folder for metrics.json, report.md and plots")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("quantize", help="measure a checkpoint's INT8 calibration, for backend onnxruntime-int8",
                       epilog=f"example: {EXAMPLES['quantize']}")
    p.add_argument("checkpoint", nargs="?", help="checkpoint (default: the bundled model)")
    p.add_argument("--data", nargs="+", help="calibration sources, FORMAT:PATH or bags (default: the real sets of the "
                                             "checkpoint's own training recipe)")
    p.add_argument("--count", type=int, default=12, help="frames, spread evenly over the sources (default: %(default)s)")
    p.add_argument("--rows", type=int, help="network rows to calibrate at (default: the checkpoint's recommended height)")
    p.add_argument("--out", help="calibration file (default: beside the checkpoint, NAME.int8.json)")
    camera_options(p)
    p.set_defaults(func=cmd_quantize)

    p = sub.add_parser("average", help="average the weights of several checkpoints of one run (SWA-style)",
                       epilog=f"example: {EXAMPLES['average']}")
    p.add_argument("checkpoints", nargs="+", help="two or more checkpoints of one run (one architecture)")
    p.add_argument("--out", required=True, help="the averaged model's checkpoint")
    p.add_argument("--fp32", action="store_true", help="store float32 weights (default: fp16, as the bundled model)")
    p.set_defaults(func=cmd_average)

    p = sub.add_parser("make-sample-bag", help="regenerate the synthetic sample bag of bags/",
                       epilog="example: gvdepth make-sample-bag bags/sample_synthetic")
    p.add_argument("output")
    p.add_argument("--frames", type=int, default=12)
    p.set_defaults(func=cmd_make_sample_bag)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (OSError, ValueError, LookupError, RuntimeError) as err:
        # a missing file, a folder of the wrong layout, a bad config or checkpoint: one line, not a traceback
        # (bugs of ours, e.g. TypeError or AttributeError, still show theirs)
        print(f"gvdepth {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
