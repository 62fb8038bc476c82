"""INT8 for ONNX Runtime: the predictor's graph with the decoder and the cue UNets in INT8 and the encoder in fp32.

Static QDQ quantization of the convolutions outside the encoder: per-channel s8 weights, u8 activations, MinMax
ranges. Why that split (docs/results/history/quantize_probe.md): on a CPU without VNNI all of INT8's saving is in the decoder
and the UNets, while the encoder's depthwise-separable blocks save 3% and move the depth by 7-11%.

The activation ranges are measured once per checkpoint, on frames of its own training data (:func:`calibrate`,
``gvdepth quantize``), and kept beside it as ``<checkpoint>.int8.json``: a robot quantizes from that file alone,
with no frames, and the result is cached like the fp32 graph (export.py).
"""
from __future__ import annotations

import json
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..fleet import file_digest

if TYPE_CHECKING:
    import onnx

    from ..data.base import Sample

CALIBRATION_SUFFIX = ".int8.json"
#: the calibration file's format; a file of another version is refused (measure it again)
CALIBRATION_VERSION = 1
#: frames of the training data used for the ranges unless told otherwise (MinMax settles within a few frames)
DEFAULT_CALIBRATION_FRAMES = 12


class CalibrationError(ValueError):
    """An INT8 calibration that is missing, belongs to another checkpoint, or does not fit the graph."""


def calibration_path(checkpoint: str | Path) -> Path:
    """Where the INT8 calibration of ``checkpoint`` is kept: beside it, ``<name>.int8.json``."""
    path = Path(checkpoint)
    return path.with_name(path.stem + CALIBRATION_SUFFIX)


def int8_nodes(graph: onnx.ModelProto) -> tuple[list[str], list[str]]:
    """The convolutions to quantize (outside the encoder) and the ones kept in fp32 (the encoder's)."""
    convs = [n.name for n in graph.graph.node if n.op_type == "Conv"]
    encoder = [name for name in convs if "/encoder/" in name]
    return [name for name in convs if name not in encoder], encoder


def _prepared(fp32_graph: bytes, work: Path) -> Path:
    """The fp32 graph optimised and shape-inferred as ORT's quantizer wants it (same steps for ranges and quantizing)."""
    from onnxruntime.quantization.shape_inference import quant_pre_process

    source, prepared = work / "fp32.onnx", work / "prepared.onnx"
    source.write_bytes(fp32_graph)
    quant_pre_process(str(source), str(prepared), skip_symbolic_shape=True)
    return prepared


def _quantize(prepared: Path, out: Path, ranges_file: Path, reader=None) -> None:
    import onnx
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static

    _, encoder = int8_nodes(onnx.load(str(prepared), load_external_data=False))
    quantize_static(str(prepared), str(out), reader, quant_format=QuantFormat.QDQ, per_channel=True,
                    calibrate_method=CalibrationMethod.MinMax, activation_type=QuantType.QUInt8,
                    weight_type=QuantType.QInt8, op_types_to_quantize=["Conv"], nodes_to_exclude=encoder,
                    calibration_cache_path=str(ranges_file))


def network_feed(sample: Sample, rows: int) -> dict[str, np.ndarray]:
    """The graph's inputs for one sample at ``rows`` rows, as the Predictor makes them."""
    import cv2

    from .resolution import network_size

    _, cols = network_size(rows, sample.camera.height, sample.camera.width)
    cam = sample.camera.resize(cols, rows)
    image = cv2.resize(sample.image, (cols, rows), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
    return {"image": np.ascontiguousarray(image.transpose(2, 0, 1)[None]),
            "camera": np.array([[cam.fx, cam.fy, cam.cx, cam.cy, cam.height_m, cam.pitch_rad]], np.float32)}


def spread_frames(datasets: Sequence, count: int, names: Sequence | None = None) -> tuple[list[Sample], list[str]]:
    """``count`` samples spread evenly over ``datasets`` in turn, with a ``name frame`` line each."""
    total = sum(len(d) for d in datasets)
    if total == 0:
        raise CalibrationError("the calibration datasets have no frames")
    picks = np.unique(np.linspace(0, total - 1, min(count, total)).round().astype(int))
    samples, described, offset = [], [], 0
    for k, dataset in enumerate(datasets):
        for index in picks[(picks >= offset) & (picks < offset + len(dataset))] - offset:
            samples.append(dataset[int(index)])
            described.append(f"{names[k] if names else k} frame {int(index)}")
        offset += len(dataset)
    return samples, described


def calibrate(checkpoint: str | Path, samples: Iterable[Sample], *, rows: int | None = None,
              described: Sequence[str] = (), out: str | Path | None = None, max_depth_m: float = 80.0) -> Path:
    """Measure the activation ranges of ``checkpoint``'s graph on ``samples`` at ``rows`` rows (default: the
    checkpoint's recommended inference height) and write them to ``out`` (default :func:`calibration_path`)."""
    from .checkpoint import load_checkpoint
    from .export import export_predictor_graph

    model = load_checkpoint(checkpoint)
    rows = int(rows or (model.resolution.inference_height if model.resolution else 192))
    feeds = [network_feed(sample, rows) for sample in samples]
    if not feeds:
        raise CalibrationError("no calibration frames")

    class Reader:  # onnxruntime's CalibrationDataReader protocol
        def __init__(self):
            self.items = iter(feeds)

        def get_next(self):
            return next(self.items, None)
    with tempfile.TemporaryDirectory(prefix="gvdepth_int8_") as tmp:
        work = Path(tmp)
        prepared = _prepared(export_predictor_graph(model, max_depth_m), work)
        _quantize(prepared, work / "int8.onnx", work / "ranges.json", Reader())
        ranges = json.loads((work / "ranges.json").read_text())
    record = {"version": CALIBRATION_VERSION, "checkpoint": Path(checkpoint).name,
              "checkpoint_blake2b": file_digest([checkpoint]), "rows": rows, "frames": list(described) or len(feeds),
              "method": "MinMax, per-channel s8 weights, u8 activations, QDQ; encoder convolutions in fp32",
              "ranges": ranges}
    out = Path(out) if out else calibration_path(checkpoint)
    out.write_text(json.dumps(record, indent=0) + "\n")
    return out


def read_calibration(checkpoint: str | Path, path: str | Path | None = None) -> dict[str, Any]:
    """The calibration of ``checkpoint``, checked to be its own; :class:`CalibrationError` says what to do if not."""
    path = Path(path) if path else calibration_path(checkpoint)
    if not path.is_file():
        raise CalibrationError(f"backend onnxruntime-int8 needs the INT8 calibration of {checkpoint} at {path}: "
                               f"make it with `gvdepth quantize {checkpoint}`")
    try:
        record = json.loads(path.read_text())
    except ValueError as err:
        raise CalibrationError(f"{path} is not a calibration file ({err})") from err
    if record.get("version") != CALIBRATION_VERSION or "ranges" not in record:
        raise CalibrationError(f"{path} is a calibration of another format (version {record.get('version')}, this "
                               f"code reads {CALIBRATION_VERSION}): make it again with `gvdepth quantize {checkpoint}`")
    if record.get("checkpoint_blake2b") != file_digest([checkpoint]):
        raise CalibrationError(f"{path} was measured on another checkpoint ({record.get('checkpoint')}, a different "
                               f"file from {checkpoint}): make it again with `gvdepth quantize {checkpoint}`")
    return record


def quantized_predictor_graph(model, max_depth_m: float = 80.0, calibration: dict[str, Any] | None = None) -> bytes:
    """The graph a Predictor runs (:func:`~gvdepth_core.inference.export.export_predictor_graph`), quantized to INT8
    from ``calibration`` (a record of :func:`read_calibration`) when one is given."""
    from .export import export_predictor_graph

    graph = export_predictor_graph(model, max_depth_m)
    return graph if calibration is None else quantize_graph(graph, calibration)


def quantize_graph(fp32_graph: bytes, calibration: dict[str, Any]) -> bytes:
    """The INT8 graph of ``fp32_graph`` from a calibration record (:func:`read_calibration`); raises
    :class:`CalibrationError` when the record lacks a range the graph needs (it was measured on another export)."""
    import onnx

    with tempfile.TemporaryDirectory(prefix="gvdepth_int8_") as tmp:
        work = Path(tmp)
        prepared = _prepared(fp32_graph, work)
        graph = onnx.load(str(prepared))
        quantized, _ = int8_nodes(graph)
        inputs = {i for n in graph.graph.node if n.name in set(quantized) for i in n.input[:1]}
        ranges = calibration["ranges"]
        known = set(ranges.get("data", {}))
        lacking = sorted(inputs - known)
        if lacking:
            raise CalibrationError(f"the calibration has no range for {len(lacking)} of the graph's {len(inputs)} "
                                   f"quantized inputs (e.g. {lacking[0]}): it was measured on another export of the "
                                   "model; make it again with `gvdepth quantize`")
        (work / "ranges.json").write_text(json.dumps(ranges))
        _quantize(prepared, work / "int8.onnx", work / "ranges.json")
        return (work / "int8.onnx").read_bytes()
