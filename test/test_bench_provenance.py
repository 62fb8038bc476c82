import shutil
import subprocess

import pytest
from conftest import load_bench

provenance = load_bench("provenance")


@pytest.mark.skipif(shutil.which("git") is None, reason="no git here")
def test_the_commit_is_the_checkout_s_head():
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=provenance.REPO, capture_output=True, text=True).stdout.strip()
    if not head:
        pytest.skip("not a git checkout")
    assert provenance.head_commit(short=False) == head
    short = provenance.head_commit()
    assert 7 <= len(short) < len(head) and head.startswith(short)


def test_outside_a_checkout_the_commit_is_unknown(tmp_path, monkeypatch):
    monkeypatch.setattr(provenance, "REPO", tmp_path)
    assert provenance.head_commit() == "unknown"
    monkeypatch.setattr(provenance.subprocess, "run", lambda *a, **k: (_ for _ in ()).throw(OSError("no git")))
    assert provenance.head_commit(short=False) == "unknown"
