"""Where a bench's numbers were measured: the repository and the commit checked out there (every results file
names it)."""
from __future__ import annotations

import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def head_commit(short: bool = True) -> str:
    """The commit checked out at :data:`REPO` (abbreviated unless ``short`` is false); "unknown" outside a git
    checkout or without git."""
    try:
        done = subprocess.run(["git", "rev-parse", *(["--short"] if short else []), "HEAD"], cwd=REPO,
                              capture_output=True, text=True)
    except OSError:
        return "unknown"
    return done.stdout.strip() or "unknown"


def write_report(out: str | Path, report: dict, lines: list[str]) -> None:
    """A bench's results: ``out``.json (the numbers) and ``out``.md (the table), and the table printed."""
    import json

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(report, indent=1, default=float))
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
