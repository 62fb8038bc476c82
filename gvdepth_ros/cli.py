"""``gvdepth``: one command with a subcommand per job. Each subcommand is a thin wrapper over a library call."""
from __future__ import annotations

import argparse
import importlib
import json
import platform
import sys
from pathlib import Path

EXAMPLES = {
    "info": "gvdepth info",
    "bench-model": "gvdepth bench-model --json out/bench_model.json",
    "demo": "gvdepth demo --out out/demo",
}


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
    from gvdepth_core.checkpoint import bundled_checkpoint

    print(f"bundled model  {bundled_checkpoint() or 'none yet (an untrained model is used)'}")
    print("backbones:")
    for name, note in BACKBONES.items():
        print(f"  {name:<22} {note}")
    return 0


def _model_from_args(args: argparse.Namespace):
    from gvdepth_core.checkpoint import bundled_checkpoint, load_checkpoint
    from gvdepth_core.model import build_model

    checkpoint = args.checkpoint or bundled_checkpoint()
    if checkpoint:
        return load_checkpoint(checkpoint)
    weights = "imagenet" if args.backbone == "tf_efficientnet_lite0" else None
    print(f"note: no checkpoint given and none bundled: using an untrained {args.backbone} model "
          f"(ImageNet encoder where available)", file=sys.stderr)
    return build_model(backbone=args.backbone, encoder_weights=weights)


def cmd_bench_model(args: argparse.Namespace) -> int:
    from gvdepth_core.benchmark import format_table, run_model_benchmark

    resolutions = [tuple(int(v) for v in r.split("x")) for r in args.resolutions.split(",")]
    report = run_model_benchmark(_model_from_args(args), resolutions=resolutions,
                                 backends=args.backends.split(","), runs=args.runs, threads=args.threads,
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
    from gvdepth_core.predictor import Predictor
    from gvdepth_core.preview import colorize_depth, side_by_side

    camera = kitti_like_camera()
    frame = make_demo_frame(camera)
    predictor = Predictor(_model_from_args(args), backend=args.backend, threads=args.threads,
                          inference_height=args.inference_height)
    pred = predictor.predict(frame, camera, "rgb8")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    preview = side_by_side(frame[..., ::-1], colorize_depth(pred.depth), colorize_depth(pred.depth_focal),
                           colorize_depth(pred.depth_vertical))
    cv2.imwrite(str(out / "demo_preview.png"), preview)
    valid = pred.depth[~(pred.depth != pred.depth)]
    print(f"frame {camera.width}x{camera.height}, inference {pred.inference_ms:.0f} ms ({args.backend}), "
          f"depth {valid.min():.1f}-{valid.max():.1f} m over {valid.size} valid pixels")
    print(f"preview (image | fused | focal cue | vertical cue): {out / 'demo_preview.png'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gvdepth", description="GVDepth: metric monocular depth for ground vehicles.",
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="examples:\n" + "\n".join(f"  {e}" for e in EXAMPLES.values()))
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("info", help="versions, threads, rclpy, available backbones", epilog=f"example: {EXAMPLES['info']}")
    p.set_defaults(func=cmd_info)

    def model_options(p: argparse.ArgumentParser) -> None:
        p.add_argument("--checkpoint", help="GVDepth checkpoint (default: the bundled model, else an untrained one)")
        p.add_argument("--backbone", default="tf_efficientnet_lite0", help="backbone of the untrained model (default: %(default)s)")
        p.add_argument("--threads", type=int, default=2, help="intra-op threads (default: %(default)s)")

    p = sub.add_parser("bench-model", help="model speed: eager / TorchScript / compile / onnxruntime",
                       epilog=f"example: {EXAMPLES['bench-model']}")
    model_options(p)
    p.add_argument("--resolutions", default="96x320,192x640,384x1280", help="HxW list (default: %(default)s)")
    p.add_argument("--backends", default="eager,torchscript,onnxruntime",
                   help="comma list of eager, torchscript, compile, onnxruntime (default: %(default)s)")
    p.add_argument("--runs", type=int, default=10, help="timed runs per case (default: %(default)s)")
    p.add_argument("--json", help="write the report as JSON here")
    p.set_defaults(func=cmd_bench_model)

    p = sub.add_parser("demo", help="predict depth on a generated frame and write a coloured preview",
                       epilog=f"example: {EXAMPLES['demo']}")
    model_options(p)
    p.add_argument("--backend", default="onnxruntime", choices=("torch", "onnxruntime"))
    p.add_argument("--inference-height", type=int, default=192)
    p.add_argument("--out", default="out/demo", help="output folder (default: %(default)s)")
    p.set_defaults(func=cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
