"""ONNX export with the camera as a graph input: one file serves every camera and image size."""
from __future__ import annotations

import io
import warnings
from pathlib import Path

import torch

from .model import OUTPUT_NAMES, GVDepthModel, OnnxWrapper

ONNX_OPSET = 17
ONNX_INPUTS = ("image", "camera")


def export_onnx(model: GVDepthModel, path: str | Path | None = None, *, sample_height: int = 192,
                sample_width: int = 640) -> bytes:
    """Export ``model`` (eval mode) to ONNX; writes ``path`` if given and returns the serialized graph.

    Inputs: ``image`` float32 [B, 3, H, W] RGB in [0, 1] and ``camera`` float32 [B, 6]
    (fx, fy, cx, cy, height_m, pitch_rad); B, H and W are dynamic. Outputs: :data:`OUTPUT_NAMES`.
    The sample size only traces the graph; padding to the encoder stride is computed in the graph.
    """
    return export_graph(OnnxWrapper(model), OUTPUT_NAMES, path, sample_height=sample_height, sample_width=sample_width)


def export_graph(module: torch.nn.Module, output_names: tuple[str, ...], path: str | Path | None = None, *,
                 sample_height: int = 192, sample_width: int = 640) -> bytes:
    """Export any module of ``(image, camera)`` as :func:`export_onnx` does, whose outputs are ``output_names``
    maps [B, C, H, W] (a tuple, or one tensor for one name). Leaves every submodule in the mode it had."""
    # Export runs the module in eval mode and then restores modes recursively from the top module's
    # flag, which would leave a wrapped eval-mode model training (BatchNorm on batch statistics).
    modes = [(m, m.training) for m in module.modules()]
    module.eval()
    image = torch.rand(1, 3, sample_height, sample_width)
    camera = torch.tensor([[sample_width * 1.1, sample_width * 1.1, sample_width / 2, sample_height / 2, 1.65, -0.01]])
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
