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
    # The wrapper must be in eval mode itself: export restores the wrapper's mode recursively afterwards,
    # which would otherwise leave ``model`` training (BatchNorm on batch statistics).
    was_training = model.training
    wrapper = OnnxWrapper(model).eval()
    image = torch.rand(1, 3, sample_height, sample_width)
    camera = torch.tensor([[sample_width * 1.1, sample_width * 1.1, sample_width / 2, sample_height / 2, 1.65, -0.01]])
    dynamic = {"image": {0: "batch", 2: "height", 3: "width"}, "camera": {0: "batch"}}
    dynamic.update({name: {0: "batch", 2: "height", 3: "width"} for name in OUTPUT_NAMES})
    buffer = io.BytesIO()
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # tracer warnings about shape arithmetic, which is intended
        torch.onnx.export(wrapper, (image, camera), buffer, input_names=list(ONNX_INPUTS),
                          output_names=list(OUTPUT_NAMES), dynamic_axes=dynamic, opset_version=ONNX_OPSET,
                          dynamo=False)
    model.train(was_training)
    data = buffer.getvalue()
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_bytes(data)
    return data
