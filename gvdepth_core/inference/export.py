"""ONNX export with the camera as a graph input: one file serves every camera and image size."""
from __future__ import annotations

import hashlib
import io
import logging
import os
import warnings
from collections.abc import Callable
from pathlib import Path

from typing import TYPE_CHECKING

from .. import DEFAULT_CAMERA_HEIGHT_M, cache_dir

if TYPE_CHECKING:
    import torch

    from ..model import GVDepthModel

ONNX_OPSET = 17
ONNX_INPUTS = ("image", "camera")


def export_onnx(model: GVDepthModel, path: str | Path | None = None, *, sample_height: int = 192,
                sample_width: int = 640) -> bytes:
    """Export ``model`` (eval mode) to ONNX; writes ``path`` if given and returns the serialized graph.

    Inputs: ``image`` float32 [B, 3, H, W] RGB in [0, 1] and ``camera`` float32 [B, 6]
    (fx, fy, cx, cy, height_m, pitch_rad); B, H and W are dynamic. Outputs: :data:`OUTPUT_NAMES`.
    The sample size only traces the graph; padding to the encoder stride is computed in the graph.
    """
    from ..model import OUTPUT_NAMES, OnnxWrapper

    return export_graph(OnnxWrapper(model), OUTPUT_NAMES, path, sample_height=sample_height, sample_width=sample_width)


def export_graph(module: torch.nn.Module, output_names: tuple[str, ...], path: str | Path | None = None, *,
                 sample_height: int = 192, sample_width: int = 640) -> bytes:
    """Export any module of ``(image, camera)`` as :func:`export_onnx` does, whose outputs are ``output_names``
    maps [B, C, H, W] (a tuple, or one tensor for one name). Leaves every submodule in the mode it had."""
    # Export runs the module in eval mode and then restores modes recursively from the top module's
    # flag, which would leave a wrapped eval-mode model training (BatchNorm on batch statistics).
    modes = [(m, m.training) for m in module.modules()]
    module.eval()
    import torch

    image = torch.rand(1, 3, sample_height, sample_width)
    camera = torch.tensor([[sample_width * 1.1, sample_width * 1.1, sample_width / 2, sample_height / 2, DEFAULT_CAMERA_HEIGHT_M, -0.01]])
    dynamic = {"image": {0: "batch", 2: "height", 3: "width"}, "camera": {0: "batch"}}
    dynamic.update({name: {0: "batch", 2: "height", 3: "width"} for name in output_names})
    buffer = io.BytesIO()
    try:
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # tracer warnings about shape arithmetic, which is intended
            torch.onnx.export(module, (image, camera), buffer, input_names=list(ONNX_INPUTS),
                              output_names=list(output_names), dynamic_axes=dynamic, opset_version=ONNX_OPSET,
                              dynamo=False)
    finally:
        for m, training in modes:
            m.training = training
    data = buffer.getvalue()
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_bytes(data)
    return data


def export_predictor_graph(model: GVDepthModel, max_depth_m: float = 80.0) -> bytes:
    """The fp32 graph a :class:`~gvdepth_core.inference.predictor.Predictor` runs (model/graph.py's PredictionGraph);
    :func:`gvdepth_core.inference.quantize.quantized_predictor_graph` is its INT8 form."""
    from ..model.graph import PredictionGraph

    return export_graph(PredictionGraph(model, max_depth_m).cpu(), ("maps",))


_log = logging.getLogger("gvdepth.export")
#: the sources whose code shapes an exported graph (relative to gvdepth_core): a change to any of them changes the
#: cache key
_GRAPH_SOURCES = ("model/network.py", "model/encoders.py", "geometry/formulas.py", "inference/predictor.py",
                  "inference/export.py", "inference/quantize.py")


def graph_key(module: torch.nn.Module, output_names: tuple[str, ...], *settings: object) -> str:
    """What an exported graph depends on: every parameter and buffer of ``module`` (the checkpoint's content and
    the graph's own constants, e.g. max_depth), the output names, ``settings``, the code that builds the graph
    and the torch / onnx / onnxruntime versions."""
    import onnx
    import onnxruntime
    import torch

    digest = hashlib.blake2b(digest_size=16)
    state = module.state_dict()
    # non-persistent buffers (the graph's constants, e.g. max_depth) are not in the state dict
    for name, tensor in list(state.items()) + [(f"buffer:{n}", b) for n, b in module.named_buffers() if n not in state]:
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    here = Path(__file__).resolve().parents[1]
    for source in _GRAPH_SOURCES:
        digest.update((here / source).read_bytes())
    digest.update(repr((output_names, settings, ONNX_OPSET, torch.__version__, onnx.__version__,
                        onnxruntime.__version__)).encode())
    return digest.hexdigest()


def checkpoint_graph_key(checkpoint: str | Path, *settings: object) -> str:
    """What the predictor's graph of a checkpoint file depends on, known without torch: the file's bytes, the code
    that builds the graph, ``settings`` and the installed torch / onnx / onnxruntime versions (read from the
    package metadata, not imported)."""
    from importlib.metadata import PackageNotFoundError, version

    def installed(name: str) -> str:
        try:
            return version(name)
        except PackageNotFoundError:
            return "none"
    digest = hashlib.blake2b(digest_size=16)
    digest.update(Path(checkpoint).read_bytes())
    here = Path(__file__).resolve().parents[1]
    for source in _GRAPH_SOURCES + ("model/graph.py",):
        digest.update((here / source).read_bytes())
    digest.update(repr((settings, ONNX_OPSET, installed("torch"), installed("onnx"), installed("onnxruntime"))).encode())
    return "checkpoint-" + digest.hexdigest()


def cached_checkpoint_graph(checkpoint: str | Path, max_depth_m: float, load: Callable[[bytes], object],
                            directory: Path | None = None, variant: tuple = ()) -> tuple[object, dict] | None:
    """``load(graph bytes)`` of the predictor's exported graph of ``checkpoint`` and the facts it needs beside it
    (resolution band, σ/D gate, layout prior), from the cache; None when not kept yet, or when the kept graph does
    not load (with a log line: the caller exports it again). What lets a start skip torch. ``variant``: what else made
    the graph (e.g. INT8 and its calibration's digest), part of the key."""
    import json

    path = Path(checkpoint)
    if not path.is_file():
        return None
    base = (directory or cache_dir()) / checkpoint_graph_key(path, "maps", float(max_depth_m), *variant)
    try:
        graph, facts = base.with_suffix(".onnx").read_bytes(), json.loads(base.with_suffix(".json").read_text())
    except (OSError, ValueError):
        return None
    try:
        return load(graph), facts
    except Exception as err:  # onnxruntime raises its own types for a truncated or corrupt graph
        _log.warning("cached ONNX graph %s does not load (%s); exporting it again", base.with_suffix(".onnx"), err)
        return None


def keep_checkpoint_graph(checkpoint: str | Path, max_depth_m: float, graph: bytes, model: GVDepthModel,
                          directory: Path | None = None, variant: tuple = ()) -> None:
    """Keep ``graph`` (the predictor's graph of ``model``, loaded from ``checkpoint``) under the checkpoint's key, with
    the model's facts, for :func:`cached_checkpoint_graph`; a cache that cannot be written is skipped with a log line."""
    import json

    directory = directory or cache_dir()
    base = directory / checkpoint_graph_key(checkpoint, "maps", float(max_depth_m), *variant)
    band, prior = model.resolution, getattr(model, "layout_prior", None)
    facts = {"resolution": {**band.to_dict(), "source": band.source} if band is not None else None,
             "recommended_gate": getattr(model, "recommended_gate", None),
             "layout_prior": prior.to_dict() if prior is not None else None}
    try:
        directory.mkdir(parents=True, exist_ok=True)
        for suffix, data in ((".onnx", graph), (".json", json.dumps(facts).encode())):
            partial = base.with_suffix(f".{os.getpid()}.partial")
            partial.write_bytes(data)
            partial.replace(base.with_suffix(suffix))  # atomic; the .json last, so a reader never sees facts alone
    except OSError as err:
        _log.warning("cannot keep the exported ONNX graph in %s (%s)", directory, err)


def cached_graph(module: torch.nn.Module, output_names: tuple[str, ...], load: Callable[[bytes], object],
                 *settings: object, directory: Path | None = None) -> object:
    """``load(graph bytes)`` of the exported graph, from the cache when a graph with the same :func:`graph_key` is
    there; exported (and kept) otherwise. A cached file that fails to load is rebuilt, with a log line; a cache
    that cannot be written is skipped, with a log line."""
    directory = directory or cache_dir()
    path = directory / f"{graph_key(module, output_names, *settings)}.onnx"
    if path.is_file():
        try:
            return load(path.read_bytes())
        except Exception as err:  # onnxruntime raises its own types for a truncated or corrupt graph
            _log.warning("cached ONNX graph %s does not load (%s); exporting it again", path, err)
    data = export_graph(module, output_names)
    try:
        directory.mkdir(parents=True, exist_ok=True)
        partial = path.with_suffix(f".{os.getpid()}.partial")
        partial.write_bytes(data)
        partial.replace(path)  # atomic: a concurrent reader sees the whole file or none
    except OSError as err:
        _log.warning("cannot keep the exported ONNX graph in %s (%s); exporting it on every start", directory, err)
    return load(data)
