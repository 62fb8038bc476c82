#!/usr/bin/env python3
"""ONNX Runtime static INT8 of the predictor's graph, side by side with fp32: which convolutions to quantize, QOperator
or QDQ, depthwise layers left in fp32 or not; time per frame (1 thread, interleaved rounds, in-round ratios) and how
far each variant's fused depth moves from fp32's on a held-out frame; writes docs/results/quantize_probe.{md,json}.

    python bench/quantize_probe.py [--checkpoint PATH] [--rounds 8]

Calibration: 8 frames of the city drive 0005 (frames 0-88, MinMax unless said, per-channel s8 weights, u8 activations); the
frame compared is frame 100 (held out). The graph is the one the Predictor exports (192 x 636 for KITTI).
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from provenance import REPO, head_commit

from gvdepth_core.inference.checkpoint import BUNDLED_CHECKPOINT

CITY = REPO.parent / "shared" / "data" / "kitti_raw" / "2011_09_26" / "2011_09_26_drive_0005_sync"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", default=str(BUNDLED_CHECKPOINT))
    parser.add_argument("--rounds", type=int, default=8)
    parser.add_argument("--out", default=str(REPO / "docs" / "results" / "quantize_probe"))
    args = parser.parse_args(argv)
    import onnx
    import onnxruntime as ort
    from onnxruntime.quantization import CalibrationDataReader, CalibrationMethod, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    from gvdepth_core.data.kitti import KittiRaw
    from gvdepth_core.inference.export import export_graph
    from gvdepth_core.inference.checkpoint import load_checkpoint
    from gvdepth_core.model.graph import PredictionGraph
    from gvdepth_core.inference.quantize import network_feed

    work = Path(tempfile.mkdtemp(prefix="gvdepth_int8_"))
    fp32 = work / "fp32.onnx"
    fp32.write_bytes(export_graph(PredictionGraph(load_checkpoint(args.checkpoint), 80.0), ("maps",)))
    drive = KittiRaw(CITY)
    calibration = [network_feed(drive[i], 192) for i in (0, 15, 30, 45, 60, 75, 85, 88)]
    held_out = network_feed(drive[100], 192)

    class Reader(CalibrationDataReader):
        def __init__(self):
            self.items = iter(calibration)

        def get_next(self):
            return next(self.items, None)
    graph = onnx.load(str(fp32))
    convs = [n.name for n in graph.graph.node if n.op_type == "Conv"]
    depthwise = {n.name for n in graph.graph.node if n.op_type == "Conv"
                 and any(a.name == "group" and a.i > 1 for a in n.attribute)}
    not_encoder = {c for c in convs if "/encoder/" not in c}
    prepared = work / "prepared.onnx"
    quant_pre_process(str(fp32), str(prepared), skip_symbolic_shape=True)
    minmax, percentile = CalibrationMethod.MinMax, CalibrationMethod.Percentile
    variants = {"onnxruntime-int8 QOperator, every conv": (QuantFormat.QOperator, set(), minmax),
                "onnxruntime-int8 QOperator, depthwise in fp32": (QuantFormat.QOperator, depthwise, minmax),
                "onnxruntime-int8 QDQ, depthwise in fp32": (QuantFormat.QDQ, depthwise, minmax),
                "onnxruntime-int8 QOperator, encoder only": (QuantFormat.QOperator, not_encoder, minmax),
                "onnxruntime-int8 QDQ, depthwise in fp32, percentile calibration": (QuantFormat.QDQ, depthwise, percentile),
                "onnxruntime-int8 QDQ, decoder and UNets only": (QuantFormat.QDQ, set(convs) - not_encoder, minmax)}
    paths = {"onnxruntime fp32": fp32}
    for name, (fmt, excluded, method) in variants.items():
        path = work / f"{len(paths)}.onnx"
        quantize_static(str(prepared), str(path), Reader(), quant_format=fmt, per_channel=True, calibrate_method=method,
                        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8, op_types_to_quantize=["Conv"],
                        nodes_to_exclude=sorted(excluded))
        paths[name] = path

    def session(path):
        options = ort.SessionOptions()
        options.intra_op_num_threads, options.inter_op_num_threads = 1, 1
        return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    sessions = {name: session(path) for name, path in paths.items()}
    reference = sessions["onnxruntime fp32"].run(None, held_out)[0][0, 0]
    rows = {}
    for name, s in sessions.items():
        depth = s.run(None, held_out)[0][0, 0]
        ok = np.isfinite(depth) & np.isfinite(reference)
        rows[name] = {"depth_change_median": float(np.median(np.abs(depth[ok] - reference[ok]) / reference[ok])),
                      "times_ms": []}
    for _ in range(args.rounds):
        for name, s in sessions.items():
            start = time.perf_counter()
            s.run(None, held_out)
            rows[name]["times_ms"].append((time.perf_counter() - start) * 1000)
    base = np.array(rows["onnxruntime fp32"]["times_ms"])
    for row in rows.values():
        row["ms_median"] = float(np.median(row["times_ms"]))
        row["ratio"] = float(np.median(np.array(row["times_ms"]) / base))
    commit = head_commit()
    lines = ["# INT8 with ONNX Runtime: the probe", "",
             f"Made by `python bench/quantize_probe.py` at commit {commit} ({time.strftime('%Y-%m-%d')}), model "
             f"`{Path(args.checkpoint).name}`, its predictor graph at 192×636, 1 thread, {args.rounds} interleaved rounds "
             f"(ratios in-round against fp32); {len(convs)} convolutions, {len(depthwise)} depthwise. Depth change: the "
             "median relative change of the fused depth from fp32's on frame 100 of the city drive (held out; "
             "calibration on 8 of its frames 0-88).", "",
             "| variant | ms | × fp32 | depth change (median) |", "|---|---|---|---|"]
    lines += [f"| {name} | {r['ms_median']:.1f} | {r['ratio']:.3f} | {r['depth_change_median']:.1%} |" for name, r in rows.items()]
    out = Path(args.out)
    out.with_suffix(".json").write_text(json.dumps({"commit": commit, "rows": rows}, indent=1))
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
