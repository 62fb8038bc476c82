"""bench/real_accuracy.py: notes added after a run re-render its report without scoring the sets again."""
import json
import shutil
from pathlib import Path

import pytest

from conftest import load_bench

REPO = Path(__file__).resolve().parents[1]
STORED = REPO / "docs" / "results" / "history" / "stereo_check"  # a committed report of the current format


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


def _row(name, fused, obstacles, near, ground, analytic, height="192", real=True, training=False, sky=None,
         phantoms=None):
    row = {"set": name, "height": height, "real": real, "training": training, "fused": {"abs_rel": fused},
           "regions": {"obstacles": {"fused": {"abs_rel": obstacles}}, "near_obstacles": {"fused": {"abs_rel": near}},
                       "ground": {"fused": {"abs_rel": ground}, "analytic": {"abs_rel": analytic}}},
           "sky": {"sky_pixels": 1000, "published_fused": 0.5, "published_fused_gated": {"0.2": sky}} if sky is not None else {}}
    if phantoms is not None:
        row["scan"] = {"phantom_share": phantoms}
    return row


def _report(model_rows, baseline_name="gvdepth_lite0_kitti.pt"):
    default = [_row("sfnd", 0.12, 0.13, 0.13, 0.08, 0.017), _row("ddad", 0.5, 0.9, 1.0, 0.05, 0.046),
               _row("sfnd", 0.2, 0.2, 0.2, 0.2, 0.017, height="128")]
    return {"default_height": 192, "models": {"model candidate.pt": model_rows, f"baseline {baseline_name}": default}}


def test_the_default_rule_wants_every_set_better_and_the_ground_near_the_analytic():
    bench = load_bench("real_accuracy")
    # the ground limit is max(1.3x, +0.02): 0.037 where the analytic is 0.017, 0.066 where it is 0.046, 0.13 at 0.1
    passing = [_row("sfnd", 0.09, 0.09, 0.09, 0.036, 0.017), _row("ddad", 0.4, 0.6, 0.7, 0.065, 0.046),
               _row("sfnd", 0.5, 0.5, 0.5, 0.5, 0.017, height="128"),  # another height: not the rule's
               _row("train:sfnd", 0.5, 0.5, 0.5, 0.5, 0.017, training=True)]  # training frames: not the rule's
    rule = bench.default_rule(_report(passing))
    assert rule["met"] and set(rule["sets"]) == {"sfnd", "ddad"}
    assert rule["sets"]["sfnd"]["ground"] == pytest.approx([0.036, 0.017, 0.037])
    assert rule["sets"]["ddad"]["ground"][2] == pytest.approx(0.066)
    report = _report(passing)
    report["models"]["baseline gvdepth_lite0_kitti.pt"][1] = _row("ddad", 0.5, 0.9, 1.0, 0.05, 0.1)
    report["models"]["model candidate.pt"][1] = _row("ddad", 0.4, 0.6, 0.7, 0.125, 0.1)
    assert bench.default_rule(report)["sets"]["ddad"]["ground"][2] == pytest.approx(0.13)
    ground_over = [passing[0], _row("ddad", 0.4, 0.6, 0.7, 0.067, 0.046)]
    assert not bench.default_rule(_report(ground_over))["met"]
    near_worse = [_row("sfnd", 0.09, 0.09, 0.14, 0.03, 0.017), passing[1]]
    rule = bench.default_rule(_report(near_worse))
    assert not rule["met"] and not rule["sets"]["sfnd"]["met"] and rule["sets"]["ddad"]["met"]
    markdown_lines = "\n".join(bench.default_rule_lines(_report(near_worse)))
    assert "## Can it be the default?" in markdown_lines and "**No.**" in markdown_lines
    assert "| sfnd | 0.090 / 0.120 | 0.090 / 0.130 | 0.140 / 0.130 **worse** |" in markdown_lines


def test_the_default_rule_refuses_a_model_that_wins_everywhere_but_publishes_the_sky_or_phantoms():
    bench = load_bench("real_accuracy")
    base = [_row("sfnd", 0.12, 0.13, 0.13, 0.08, 0.017, phantoms=0.10),
            _row("ddad", 0.5, 0.9, 1.0, 0.05, 0.046, sky=0.006, phantoms=0.01)]
    report = lambda rows: {"default_height": 192, "models": {"model m.pt": rows, "baseline gvdepth_lite0_kitti.pt": base}}  # noqa: E731
    better = lambda sky, phantoms: [_row("sfnd", 0.09, 0.09, 0.09, 0.03, 0.017, phantoms=0.11),  # noqa: E731
                                    _row("ddad", 0.4, 0.6, 0.7, 0.06, 0.046, sky=sky, phantoms=phantoms)]
    assert bench.default_rule(report(better(0.04, 0.02)))["met"]  # 4% of the sky, phantoms 1 point up: allowed
    sky = bench.default_rule(report(better(0.08, 0.02)))  # better on every number, but 8% of the real sky near
    assert not sky["met"] and not sky["sets"]["ddad"]["met"] and sky["sets"]["ddad"]["sky"] == [0.08, 0.006]
    assert not bench.default_rule(report(better(0.04, 0.252)))["met"]  # the candidate's 25% phantom bearings
    lines = "\n".join(bench.default_rule_lines(report(better(0.08, 0.02))))
    assert "8.0% / 0.6% **over**" in lines and "**No.**" in lines


def test_the_default_rule_needs_the_bundled_default_as_the_baseline():
    bench = load_bench("real_accuracy")
    assert bench.default_rule(_report([_row("sfnd", 0.09, 0.09, 0.09, 0.03, 0.017)], "v1.pt")) is None
