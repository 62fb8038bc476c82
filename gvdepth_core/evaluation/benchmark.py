"""Model speed benchmark: eager, TorchScript, torch.compile and onnxruntime side by side in one run.

Also measures the machine's sustained conv throughput in the same run, so that each backend's
achieved GFLOP/s can be read against the physical limit of this machine at this moment.
"""
from __future__ import annotations

import platform
import time
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.flop_counter import FlopCounterMode

from .. import DEFAULT_CAMERA_HEIGHT_M
from ..geometry.formulas import Camera
from ..model import GVDepthModel, OnnxWrapper

DEFAULT_RESOLUTIONS = ((96, 320), (192, 640), (384, 1280))
DEFAULT_BACKENDS = ("eager", "torchscript", "onnxruntime")
#: onnxruntime and onnxruntime-int8 time the Predictor's graph (PredictionGraph), the INT8 one from a calibration
ALL_BACKENDS = ("eager", "torchscript", "compile", "onnxruntime", "onnxruntime-int8")


def _time(fn: Callable[[], Any], runs: int, warmup: int = 2) -> list[float]:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) * 1000.0)
    return times


def _inputs(height: int, width: int) -> tuple[torch.Tensor, torch.Tensor]:
    """A random image and a KITTI-like camera (focal 1.13 widths) at the given size."""
    camera = Camera(width * 1.13, width * 1.13, width / 2, height * 0.46, width, height, DEFAULT_CAMERA_HEIGHT_M,
                    -0.0116).tensor()[None]
    return torch.rand(1, 3, height, width), camera


def machine_gflops(runs: int = 5) -> float:
    """Sustained GFLOP/s of a large dense 3x3 convolution (256 -> 256 channels, 96 x 160)."""
    x = torch.randn(1, 256, 96, 160)
    w = torch.randn(256, 256, 3, 3)
    flops = 2 * 9 * 256 * 256 * 96 * 160
    with torch.inference_mode():
        times = _time(lambda: F.conv2d(x, w, padding=1), runs)
    return flops / (float(np.median(times)) / 1000.0) / 1e9


def count_gflops(model: GVDepthModel, image: torch.Tensor, camera: torch.Tensor) -> float:
    with torch.inference_mode(), FlopCounterMode(display=False) as counter:
        model(image, camera)
    return counter.get_total_flops() / 1e9


def _runner(backend: str, model: GVDepthModel, image: torch.Tensor, camera: torch.Tensor,
            threads: int, calibration: dict | None = None) -> Callable[[], Any]:
    if backend == "eager":
        return lambda: model(image, camera)
    if backend == "torchscript":
        with torch.inference_mode(), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # TorchScript's deprecation and tracer warnings
            traced = torch.jit.freeze(torch.jit.trace(OnnxWrapper(model).eval(), (image, camera), check_trace=False))
            traced = torch.jit.optimize_for_inference(traced)
        return lambda: traced(image, camera)
    if backend == "compile":
        compiled = torch.compile(model, dynamic=False)
        return lambda: compiled(image, camera)
    if backend in ("onnxruntime", "onnxruntime-int8"):  # the graph the Predictor runs, as it runs it
        import onnxruntime as ort

        from ..inference.quantize import quantized_predictor_graph

        if backend == "onnxruntime-int8" and calibration is None:
            raise ValueError("onnxruntime-int8 is timed with the checkpoint's INT8 calibration (gvdepth quantize)")
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        graph = quantized_predictor_graph(model, calibration=calibration if backend == "onnxruntime-int8" else None)
        session = ort.InferenceSession(graph, options, providers=["CPUExecutionProvider"])
        feeds = {"image": image.numpy(), "camera": camera.numpy()}
        return lambda: session.run(None, feeds)
    raise ValueError(f"unknown backend {backend!r}; choose from {ALL_BACKENDS}")


def run_model_benchmark(model: GVDepthModel, *, resolutions: Sequence[tuple[int, int]] = DEFAULT_RESOLUTIONS,
                        backends: Sequence[str] = DEFAULT_BACKENDS, runs: int = 10, threads: int = 2,
                        calibration: dict | None = None,
                        progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Time ``model`` at each resolution on each backend (``calibration``: the model's INT8 calibration record, for
    onnxruntime-int8). Returns the JSON-ready result."""
    for backend in backends:
        if backend not in ALL_BACKENDS:
            raise ValueError(f"unknown backend {backend!r}; choose from {ALL_BACKENDS}")
    torch.set_num_threads(threads)
    model = model.eval()
    params = sum(p.numel() for p in model.parameters())
    peak = machine_gflops()
    results = []
    for height, width in resolutions:
        image, camera = _inputs(height, width)
        gflops = count_gflops(model, image, camera)
        for backend in backends:
            if progress:
                progress(f"{height}x{width} {backend}")
            with torch.inference_mode():
                fn = _runner(backend, model, image, camera, threads, calibration)
                times = _time(fn, runs)
            median = float(np.median(times))
            results.append({"height": height, "width": width, "backend": backend, "median_ms": median,
                            "p90_ms": float(np.percentile(times, 90)), "gflops": gflops, "params": params,
                            "achieved_gflops_per_s": gflops / (median / 1000.0),
                            "fraction_of_machine": gflops / (median / 1000.0) / peak, "runs": len(times)})
    return {"machine_gflops": peak, "threads": threads, "config": model.config.to_dict(),
            "torch": torch.__version__, "processor": platform.processor() or platform.machine(),
            "results": results}


def format_table(report: dict[str, Any]) -> str:
    """Markdown table of a :func:`run_model_benchmark` report."""
    lines = [f"machine: {report['machine_gflops']:.0f} GFLOP/s sustained (3x3 conv), {report['threads']} threads",
             "", "| resolution | backend | params (M) | GFLOPs | median ms | p90 ms | GFLOP/s | % of machine |",
             "|---|---|---|---|---|---|---|---|"]
    for r in report["results"]:
        lines.append(f"| {r['height']}x{r['width']} | {r['backend']} | {r['params'] / 1e6:.2f} | {r['gflops']:.2f} | "
                     f"{r['median_ms']:.1f} | {r['p90_ms']:.1f} | {r['achieved_gflops_per_s']:.0f} | "
                     f"{100 * r['fraction_of_machine']:.0f}% |")
    return "\n".join(lines)


def compare_latency(models: dict[str, GVDepthModel], *, height: int = 192, width: int = 640, threads: int = 2,
                    rounds: int = 5, runs: int = 10, reference: str | None = None,
                    sizes: dict[str, tuple[int, int]] | None = None, calibrations: dict[str, dict] | None = None,
                    progress: Callable[[str], None] | None = None) -> dict[str, dict[str, float]]:
    """onnxruntime latency of several models side by side: each round times every model in turn (``runs`` calls,
    their median), so a load change on a shared machine hits all of them alike; the ratio to ``reference`` (default:
    the first) is taken within each round. ``sizes``: a model's own input (rows, columns) where it is not
    ``height`` x ``width`` (a model run at a lower inference height); ``calibrations``: the models timed in INT8
    (onnxruntime-int8, from these calibration records). Returns name -> median ms, ratio (medians over rounds),
    GFLOPs, params, the input size and the backend."""
    if not models:
        raise ValueError("no models to compare")
    reference = reference or next(iter(models))
    if reference not in models:
        raise ValueError(f"reference {reference!r} is not among the models {list(models)}")
    unknown = (set(sizes or {}) | set(calibrations or {})) - set(models)
    if unknown:
        raise ValueError(f"sizes or calibrations for models not compared: {sorted(unknown)}")
    torch.set_num_threads(threads)
    runners, out = {}, {}
    for name, model in models.items():
        model = model.eval()
        rows, cols = (sizes or {}).get(name, (height, width))
        image, camera = _inputs(rows, cols)
        calibration = (calibrations or {}).get(name)
        backend = "onnxruntime-int8" if calibration is not None else "onnxruntime"
        out[name] = {"gflops": count_gflops(model, image, camera), "params": sum(p.numel() for p in model.parameters()),
                     "height": rows, "width": cols, "backend": backend}
        with torch.inference_mode():
            runners[name] = _runner(backend, model, image, camera, threads, calibration)
    medians: dict[str, list[float]] = {name: [] for name in models}
    for index in range(rounds):
        if progress:
            progress(f"round {index + 1}/{rounds}")
        for name, fn in runners.items():
            medians[name].append(float(np.median(_time(fn, runs, warmup=1))))
    for name in models:
        ratios = [m / r for m, r in zip(medians[name], medians[reference])]
        out[name].update(median_ms=float(np.median(medians[name])), ratio=float(np.median(ratios)),
                         rounds=rounds, runs=runs, threads=threads)
    return out


def pareto_front(points: dict[str, tuple[float, float]]) -> list[str]:
    """Names not dominated on (cost, error), both lower-is-better: no other point is at most as costly and as wrong
    and better in one of them. In input order."""
    front = []
    for name, (cost, error) in points.items():
        dominated = any(c <= cost and e <= error and (c < cost or e < error)
                        for other, (c, e) in points.items() if other != name)
        if not dominated:
            front.append(name)
    return front
