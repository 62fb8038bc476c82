#!/usr/bin/env python3
"""Accuracy per millisecond: encoders and decoder widths on one latency scale, the trained ones also scored.

    python bench/frontier.py --model v1=out/baseline/gvdepth_lite0_kitti_v1.pt \\
        --model wide=out/train_wide_mixed/last.pt --model wide@160=out/train_wide_mixed/last.pt@160
                                                             # writes docs/results/frontier.{md,json}

Every architecture (Lite0/1/2 encoders, the default and the wide decoder) is timed side by side with onnxruntime at
2 threads on a KITTI frame (375x1242) resized to 192 rows (gvdepth_core.evaluation.benchmark.compare_latency: rounds of
interleaved runs, ratios within a round, medians); latency does not depend on the weights, so the untrained ones are
timed as built. Trained checkpoints (--model NAME=PATH[@ROWS][:BACKEND]) are timed at their inference height (ROWS,
else the checkpoint's own) on their backend (onnxruntime, else onnxruntime-int8 from the checkpoint's calibration)
and scored the same way on the held-out real sets (real_accuracy.py's scoring): fused A.Rel overall, on obstacles
and near obstacles. The frontier: trained models no other is both faster and better than on mean held-out obstacle
A.Rel.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from provenance import head_commit
from real_accuracy import REPO, region, score, validation_sets

from gvdepth_core.evaluation.benchmark import compare_latency, pareto_front
from gvdepth_core.inference.checkpoint import load_checkpoint
from gvdepth_core.model import build_model
from gvdepth_core.model.network import WIDTHS
from gvdepth_core.inference.quantize import read_calibration
from gvdepth_core.inference.resolution import network_size

ARCHITECTURES = {f"lite{n} {label}": {"backbone": f"tf_efficientnet_lite{n}", **widths}
                 for n in (0, 1, 2) for label, widths in WIDTHS.items()}
HELD_OUT = ("kitti_raw_later", "kitti_city_later", "kitti_depth_gt", "ddad_scene_01")
TIMED_BACKENDS = ("onnxruntime", "onnxruntime-int8")
#: the frame the timings stand for (KITTI's), and the height the untrained architectures are timed at
FRAME = (375, 1242)
DEFAULT_ROWS = 192


def parse_model(item: str) -> tuple[str, Path, int | None, str]:
    """NAME=PATH[@ROWS][:BACKEND] -> (name, path, rows or None: the checkpoint's own inference height, backend)."""
    name, sep, rest = item.partition("=")
    head, colon, backend = rest.rpartition(":")
    rest, backend = (head, backend) if colon and backend in TIMED_BACKENDS else (rest, "onnxruntime")
    path, at, rows = rest.rpartition("@") if "@" in rest else (rest, "", "")
    if not sep or not name or not Path(path).is_file() or (at and not rows.isdigit()):
        raise ValueError(f"--model wants NAME=PATH[@ROWS][:{'|'.join(TIMED_BACKENDS)}] of an existing checkpoint, "
                         f"got {item!r}")
    return name, Path(path), int(rows) if at else None, backend


def architecture_of(config) -> str:
    for name, spec in ARCHITECTURES.items():
        if (config.backbone, config.decoder_channels, config.unet_channels) == \
                (spec["backbone"], spec["decoder_channels"], spec["unet_channels"]):
            return name
    return f"{config.backbone} {list(config.decoder_channels)}/{list(config.unet_channels)}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", action="append", default=[], metavar="NAME=PATH", help="a trained checkpoint")
    parser.add_argument("--reference", help="a trained model (NAME) the others are held to: fused and near-obstacle "
                                            "A.Rel within --tolerance of it on every held-out set, and time in-round")
    parser.add_argument("--tolerance", type=float, default=0.02, help="relative (default: %(default)s)")
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", default=str(REPO / "docs" / "results" / "frontier"))
    parser.add_argument("--table-only", action="store_true", help="rewrite the markdown from the stored JSON and notes")
    args = parser.parse_args(argv)
    out = Path(args.out)
    if args.table_only:
        stored = json.loads(out.with_suffix(".json").read_text())
        write_markdown(out, stored)
        return 0
    trained, loaded, rows_of, backend_of = {}, {}, {name: DEFAULT_ROWS for name in ARCHITECTURES}, {}
    calibrations = {}
    for item in args.model:
        try:
            name, path, rows, backend_of[name] = parse_model(item)
        except ValueError as err:
            parser.error(str(err))
        trained[name], loaded[name] = path, load_checkpoint(path)
        if backend_of[name] == "onnxruntime-int8":
            calibrations[name] = read_calibration(path)
        band = loaded[name].resolution
        rows_of[name] = rows or (band.inference_height if band is not None else DEFAULT_ROWS)

    # latency does not depend on the weights: a trained model takes the timing of its architecture at its height
    models = {name: build_model(encoder_weights=None, **spec) for name, spec in ARCHITECTURES.items()}
    arch = {**{name: name for name in models}, **{n: architecture_of(m.config) for n, m in loaded.items()}}
    # (an INT8 graph's time does depend on its calibration: each INT8 model is timed as itself)
    timing_key = {n: (arch[n] if rows_of[n] == DEFAULT_ROWS else f"{arch[n]} @{rows_of[n]}")
                  + (f" {n} int8" if n in calibrations else "") for n in arch}
    models.update({timing_key[n]: m for n, m in loaded.items() if timing_key[n] not in models})
    sizes = {timing_key[n]: network_size(rows_of[n], *FRAME) for n in arch}
    print(f"timing {len(models)} architectures side by side ({args.rounds} rounds x {args.runs} runs)", flush=True)
    timed = compare_latency(models, sizes=sizes, threads=args.threads, rounds=args.rounds, runs=args.runs,
                            calibrations={timing_key[n]: c for n, c in calibrations.items()},
                            progress=lambda m: print(f"  {m}", flush=True))
    speed = {name: timed[key] for name, key in timing_key.items()}

    sets = [s for s in validation_sets(1) if s.name in HELD_OUT]
    datasets = {s.name: s.build() for s in sets}
    rows = {}
    for name in arch:
        row = {"architecture": arch[name], **speed[name], "checkpoint": None, "sets": {}}
        if name in trained:
            row["checkpoint"] = str(trained[name])
            for s in sets:
                r = score(trained[name], s, str(rows_of[name]), args.threads, datasets[s.name], backend_of[name])
                row["sets"][s.name] = {"fused": r["fused"]["abs_rel"], "obstacles": region(r, "obstacles", "fused"),
                                       "near_obstacles": region(r, "near_obstacles", "fused")}
            row["mean_obstacles"] = sum(v["obstacles"] for v in row["sets"].values()) / len(sets)
        rows[name] = row
    if args.reference:
        if args.reference not in trained:
            parser.error(f"--reference {args.reference!r} is not one of the --model names {list(trained)}")
        ref = rows[args.reference]
        for name in trained:
            row = rows[name]
            row["time_vs_reference"] = timed[timing_key[name]]["ratio"] / timed[timing_key[args.reference]]["ratio"]
            row["within_tolerance"] = all(row["sets"][s][k] <= ref["sets"][s][k] * (1 + args.tolerance)
                                          for s in ref["sets"] for k in ("fused", "near_obstacles"))
    front = pareto_front({n: (r["median_ms"], r["mean_obstacles"]) for n, r in rows.items() if "mean_obstacles" in r})
    commit = head_commit()
    report = {"commit": commit, "command": " ".join(f"--model {m}" for m in args.model), "threads": args.threads,
              "rounds": args.rounds, "runs": args.runs, "models": rows, "frontier": front,
              "reference": args.reference, "tolerance": args.tolerance}
    out.with_suffix(".json").write_text(json.dumps(report, indent=1))
    print(write_markdown(out, report))
    return 0


def write_markdown(out: Path, report: dict) -> str:
    rows, front = report["models"], report["frontier"]
    reference = next(iter(ARCHITECTURES))
    f = (lambda x: f"{x:.3f}")
    lines = ["# Accuracy per millisecond", "",
             f"`python bench/frontier.py {report['command']}` at commit {report['commit']}. Latency: "
             f"the Predictor's graph on its backend, a {FRAME[0]}x{FRAME[1]} frame at each model's input size, "
             f"{report['threads']} threads, "
             f"{report['rounds']} rounds of {report['runs']} interleaved runs on this machine (medians; × is the ratio "
             f"to `{reference}` within each round). Accuracy: fused A.Rel at the model's input height on frames no "
             "model trained on (overall / obstacles / near obstacles). Untrained rows are timed only. Frontier: no "
             "trained model is both faster and better on mean held-out obstacles.", "",
             "| model | architecture | backend | input | params (M) | GFLOP | ms | × | " + " | ".join(HELD_OUT)
             + " | frontier |", "|---|---|---|---|---|---|---|---|" + "---|" * len(HELD_OUT) + "---|"]
    for name, r in rows.items():
        cells = [" / ".join(f(v) for v in r["sets"][s].values()) if s in r["sets"] else "not trained" for s in HELD_OUT]
        lines.append(f"| {name} | {r['architecture']} | {r.get('backend', 'onnxruntime')} | "
                     f"{r['height']}x{r['width']} | "
                     f"{r['params'] / 1e6:.2f} | {r['gflops']:.2f} | "
                     f"{r['median_ms']:.1f} | {r['ratio']:.2f} | " + " | ".join(cells)
                     + f" | {'yes' if name in front else ''} |")
    ref = report.get("reference")
    if ref:
        tol = report["tolerance"]
        lines += ["", f"Against `{ref}` (time in-round; the rule: fused and near-obstacle A.Rel within {tol:.0%} "
                  "(relative) of it on every held-out set):", "", "| model | backend | time × " + ref + " | within "
                  f"{tol:.0%} |", "|---|---|---|---|"]
        lines += [f"| {name} | {r['backend']} | {r['time_vs_reference']:.3f} | "
                  f"{'yes' if r['within_tolerance'] else 'no'} |"
                  for name, r in rows.items() if "time_vs_reference" in r]
    notes = out.with_name(f"{out.name}_notes.txt")
    if notes.is_file():
        lines += ["", "## Notes", ""] + [f"- {line}" for line in notes.read_text().splitlines() if line.strip()]
    text = "\n".join(lines) + "\n"
    out.with_suffix(".md").write_text(text)
    return text


if __name__ == "__main__":
    sys.exit(main())
