"""bench/real_accuracy.py: notes added after a run re-render its report without scoring the sets again."""
import json
import shutil
from pathlib import Path

import pytest

from conftest import load_bench

REPO = Path(__file__).resolve().parents[1]
STORED = REPO / "docs" / "results" / "stereo_check"  # a committed report of the current format


def test_table_only_rewrites_the_markdown_with_new_notes(tmp_path):
    bench = load_bench("real_accuracy")
    out = tmp_path / "report"
    shutil.copy(STORED.with_suffix(".json"), out.with_suffix(".json"))
    stored = json.loads(out.with_suffix(".json").read_text())
    notes = tmp_path / "notes.txt"
    notes.write_text("first note, written after the run\nsecond note\n")
    assert bench.main(["--table-only", "--out", str(out), "--notes", str(notes)]) == 0
    rewritten = json.loads(out.with_suffix(".json").read_text())
    assert rewritten["notes"] == ["first note, written after the run", "second note"]
    assert {k: v for k, v in rewritten.items() if k != "notes"} == {k: v for k, v in stored.items() if k != "notes"}
    markdown = out.with_suffix(".md").read_text()
    assert markdown.endswith("- first note, written after the run\n- second note\n")
    # the tables come from the stored numbers, unchanged
    assert markdown.split("## Notes")[0] == STORED.with_suffix(".md").read_text().split("## Notes")[0]


def test_table_only_keeps_the_stored_notes_without_a_notes_file(tmp_path):
    bench = load_bench("real_accuracy")
    out = tmp_path / "report"
    shutil.copy(STORED.with_suffix(".json"), out.with_suffix(".json"))
    assert bench.main(["--table-only", "--out", str(out)]) == 0
    assert out.with_suffix(".md").read_text() == STORED.with_suffix(".md").read_text()


def test_table_only_without_a_stored_report_is_a_clear_error(tmp_path, capsys):
    bench = load_bench("real_accuracy")
    with pytest.raises(SystemExit):
        bench.main(["--table-only", "--out", str(tmp_path / "missing")])
    assert "needs a stored report" in capsys.readouterr().err


def test_the_preview_caption_names_the_error_row_only_for_a_preview_that_has_it():
    bench = load_bench("real_accuracy")
    report = json.loads(STORED.with_suffix(".json").read_text())  # rendered before the row existed
    row = "the fused depth over the LiDAR's at its points"
    assert report.get("preview") and row not in bench.markdown(report)
    assert row in bench.markdown({**report, "preview_error_row": True})
