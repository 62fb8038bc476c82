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
