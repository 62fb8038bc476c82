#!/usr/bin/env python3
"""The learning curve of a training run: the validation points its checkpoint carries (every `validate_every` steps,
kept across resumed sessions), as a table and a plot; writes docs/results/history/learning_curve.{md,png,json}.

    python bench/learning_curve.py runs/gvdepth_lite0_long_video/state.pt [--compare out/probe/last.pt:name]

Each point: fused A.Rel overall and on ground / obstacles / near obstacles per validation set, at the run's
inference height, and on sets with ego-motion the photometric error above the LiDAR's top row (recorded from this
commit on); none of those frames is trained on.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from provenance import REPO, head_commit

from gvdepth_core.inference.checkpoint import read_checkpoint

COLUMNS = ("abs_rel", "ground", "obstacles", "near_obstacles", "photometric_above_lidar")


def curve_of(path: str | Path) -> tuple[list[dict], dict]:
    extra = read_checkpoint(path).get("extra") or {}
    return list(extra.get("curve", [])), {"step": extra.get("step"), "hours": extra.get("training_wall_time_s", 0) / 3600,
                                          "steps": (extra.get("train_config") or {}).get("steps")}


def plot(curves: dict[str, list[dict]], out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sets = sorted({k for c in curves.values() for p in c for k in p if k != "step"})
    columns = [m for m in COLUMNS if any(p.get(s, {}).get(m) is not None for c in curves.values() for p in c for s in sets)]
    styles = ("-", "--", ":", "-.")
    fig, axes = plt.subplots(1, len(columns), figsize=(4.5 * len(columns), 3.6), squeeze=False)
    for column, metric in enumerate(columns):
        ax = axes[0, column]
        for run, (name, curve) in enumerate(curves.items()):
            for i, vset in enumerate(sets):
                steps = [p["step"] for p in curve if vset in p and p[vset].get(metric) is not None]
                values = [p[vset][metric] for p in curve if vset in p and p[vset].get(metric) is not None]
                if steps:
                    ax.plot(steps, values, marker="o", ms=3, color=f"C{i}", linestyle=styles[run % len(styles)],
                            label=f"{vset}" + (f" ({name})" if len(curves) > 1 else ""))
        title = "photometric error above the LiDAR" if metric == "photometric_above_lidar" else \
            f"fused A.Rel: {metric.replace('_', ' ') if metric != 'abs_rel' else 'all'}"
        ax.set(title=title, xlabel="step")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint")
    parser.add_argument("--compare", action="append", default=[], metavar="PATH:NAME",
                        help="another run's checkpoint to draw beside it (dashed)")
    parser.add_argument("--name", default="run")
    parser.add_argument("--out", default=str(REPO / "docs" / "results" / "history" / "learning_curve"))
    args = parser.parse_args(argv)
    runs = {args.name: args.checkpoint, **{c.rsplit(":", 1)[1]: c.rsplit(":", 1)[0] for c in args.compare}}
    curves, facts = {}, {}
    for name, path in runs.items():
        curves[name], facts[name] = curve_of(path)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    figure = plot(curves, out.with_suffix(".png"))
    commit = head_commit()
    lines = ["# Learning curve", "", f"Made by `python bench/learning_curve.py` at commit {commit} ({time.strftime('%Y-%m-%d')}) "
             "from the validation points each checkpoint carries (fused A.Rel; frames never trained on).", ""]
    for name, curve in curves.items():
        f = facts[name]
        lines += [f"## {name}: `{runs[name]}`, step {f['step']} of {f['steps']}, {f['hours']:.2f} h of training", ""]
        sets = sorted({k for p in curve for k in p if k != "step"})
        if not curve:
            lines += ["(no validation point yet)", ""]
            continue
        lines += ["| step | " + " | ".join(f"{s}: all / ground / obstacles / near / photometric above LiDAR" for s in sets) + " |",
                  "|---|" + "---|" * len(sets)]
        for p in curve:
            cells = [" / ".join(f"{p[s][m]:.3f}" if p.get(s, {}).get(m) is not None else "-" for m in COLUMNS) for s in sets]
            lines.append(f"| {p['step']} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += [f"![learning curve]({figure.name})", ""]
    out.with_suffix(".md").write_text("\n".join(lines))
    out.with_suffix(".json").write_text(json.dumps({"runs": runs, "facts": facts, "curves": curves}, indent=1))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
