from pathlib import Path

import pytest

from gvdepth_ros import settings

DOC = Path(__file__).resolve().parents[1] / "docs" / "node.md"


def test_the_node_doc_lists_every_parameter_as_the_code_declares_it():
    """docs/node.md's table is generated from PARAMETERS; regenerate it with
    `python -m gvdepth_ros.settings --write docs/node.md` when this fails."""
    assert settings.documented_table(DOC.read_text()) == settings.markdown_table()


def test_the_table_writer_replaces_only_the_marked_table_and_says_when_there_is_none():
    doc = f"intro\n\n{settings.DOC_START} generated -->\n| old |\n{settings.DOC_END}\n\nafter\n"
    written = settings.write_table(doc)
    assert written.startswith("intro\n\n") and written.endswith("\n\nafter\n")
    assert settings.documented_table(written) == settings.markdown_table()
    assert "| `camera_height` | float | `1.65` |" in written
    with pytest.raises(ValueError, match="no parameter table"):
        settings.documented_table("no markers here")


def test_validation_names_the_reason():
    assert settings.validate("camera_height", 1.5) is None
    assert "outside" in settings.validate("camera_height", 50.0)
    assert "unknown parameter" in settings.validate("camera_hieght", 1.5)
    assert "at least 32" in settings.validate("inference_height", 16)
    for gate in ("points_max_relative_uncertainty", "depth_max_relative_uncertainty"):
        assert settings.validate(gate, -1.0) is None and settings.validate(gate, 0.0) is None
        assert "-1 (the model's), 0 (off) or positive" in settings.validate(gate, -0.5)


def test_params_files_round_trip_and_bad_ones_are_named(tmp_path):
    text = settings.params_file_text({"camera_height": 1.7, "camera_pitch": -0.01, "queue_policy": "all"}, ("note",))
    assert text.startswith("# note\ngvdepth_node:\n  ros__parameters:\n")
    path = tmp_path / "mine.yaml"
    path.write_text(text)
    assert settings.read_params_file(path) == {"camera_height": 1.7, "camera_pitch": -0.01, "queue_policy": "all"}
    path.write_text("other_node:\n  ros__parameters:\n    camera_height: 2\n")
    assert settings.read_params_file(path) == {"camera_height": 2.0}  # the only section, an int taken as float
    for text, message in (("gvdepth_node:\n  ros__parameters:\n    camera_hieght: 1.7\n", "unknown parameter"),
                          ("gvdepth_node:\n  ros__parameters:\n    camera_height: 50\n", "outside"),
                          ("camera_height: 1.7\n", "no gvdepth_node: ros__parameters"),
                          ("a:\n  ros__parameters: {}\nb:\n  ros__parameters: {}\n", "several"),
                          ("gvdepth_node: [unclosed\n", "not YAML")):
        path.write_text(text)
        with pytest.raises(ValueError, match=message):
            settings.read_params_file(path)
    with pytest.raises(ValueError, match="outside"):
        settings.params_file_text({"camera_height": 99.0})
