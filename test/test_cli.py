import json
import subprocess
import sys

import cv2
import pytest

from gvdepth_ros.cli import main


def test_help_lists_every_subcommand():
    out = subprocess.run([sys.executable, "-m", "gvdepth_ros.cli", "--help"], capture_output=True, text=True, check=True).stdout
    commands = ("info", "bench-model", "demo", "replay", "calibrate", "convert", "train", "evaluate", "quantize",
                "make-sample-bag")
    for command in commands:
        assert command in out
    for command in commands:
        sub = subprocess.run([sys.executable, "-m", "gvdepth_ros.cli", command, "--help"], capture_output=True, text=True)
        assert sub.returncode == 0 and "example:" in sub.stdout, command


def test_info_reports_versions_and_backbones(capsys):
    assert main(["info"]) == 0
    out = capsys.readouterr().out
    for word in ("torch", "timm", "rclpy", "torch threads", "tf_efficientnet_lite0", "convnext_large"):
        assert word in out


def test_bench_model_writes_the_documented_json(tmp_path, tiny_checkpoint, capsys):
    path = tmp_path / "bench.json"
    assert main(["bench-model", "--checkpoint", str(tiny_checkpoint), "--resolutions", "64x128",
                 "--backends", "eager,torchscript,onnxruntime", "--runs", "2", "--threads", "1",
                 "--json", str(path)]) == 0
    report = json.loads(path.read_text())
    assert report["machine_gflops"] > 1
    assert {r["backend"] for r in report["results"]} == {"eager", "torchscript", "onnxruntime"}
    for r in report["results"]:
        assert {"height", "width", "backend", "median_ms", "p90_ms", "gflops", "params"} <= set(r)
        assert (r["height"], r["width"]) == (64, 128) and r["median_ms"] > 0 and r["gflops"] > 0
    assert "| 64x128 | onnxruntime |" in capsys.readouterr().out


def test_demo_writes_a_preview(tmp_path, tiny_checkpoint):
    assert main(["demo", "--checkpoint", str(tiny_checkpoint), "--out", str(tmp_path), "--threads", "1"]) == 0
    preview = cv2.imread(str(tmp_path / "demo_preview.png"))
    assert preview is not None and preview.shape == (4 * 375, 1242, 3)


@pytest.mark.parametrize("argv", [["calibrate", "ddad:/nonexistent/scene"], ["evaluate", "--checkpoint", "/nope.pt",
                                                                          "--data", "synthetic:kitti:1"]])
def test_user_errors_give_one_line_and_exit_2(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"gvdepth {argv[0]}: error: ") and "Traceback" not in err and err.count("\n") == 1


def test_evaluate_takes_a_frame_range_and_reports_uncertainty(tmp_path, tiny_checkpoint):
    import json

    out = tmp_path / "eval"
    assert main(["evaluate", "--checkpoint", str(tiny_checkpoint), "--data", "synthetic:kitti:4", "--frames", "1:2",
                 "--threads", "1", "--backend", "torch", "--inference-height", "48", "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["frames_total"] == 2 and [f["name"] for f in metrics["per_frame"]] == ["kitti_0_00001", "kitti_0_00002"]
    assert set(metrics["uncertainty"]) == {"fused", "focal", "vertical"}
    assert all(len(u["curves"]["abs_rel"]["curve"]) == 100 for u in metrics["uncertainty"].values())
    assert (out / "sparsification.png").is_file() and "AURG" in (out / "report.md").read_text()

def test_evaluate_says_why_a_frame_range_does_not_fit(tiny_checkpoint, capsys):
    assert main(["evaluate", "--checkpoint", str(tiny_checkpoint), "--data", "synthetic:kitti:4", "--frames", "2:9"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("gvdepth evaluate: error: synthetic:kitti:4: ValueError: --frames 2:9:") and "beyond the dataset" in err


def test_train_init_fine_tunes_from_a_checkpoint(tmp_path, tiny_checkpoint, capsys):
    from conftest import smoke_config

    from gvdepth_core.inference.checkpoint import read_checkpoint

    config = smoke_config(tmp_path, '[{format: synthetic, preset: kitti, count: 2, width: 64}]')
    assert main(["train", "--config", str(config), "--init", str(tiny_checkpoint), "--steps", "1",
                 "--out-dir", str(tmp_path / "tuned")]) == 0
    saved = read_checkpoint(tmp_path / "tuned" / "last.pt")
    assert saved["extra"]["step"] == 1 and saved["extra"]["train_config"]["init"] == str(tiny_checkpoint)
    with pytest.raises(SystemExit, match="pick one"):
        main(["train", "--config", str(config), "--init", str(tiny_checkpoint), "--resume", str(tiny_checkpoint)])


def test_train_bag_shortcut_fine_tunes_on_a_bags_earlier_frames(tmp_path, tiny_checkpoint):
    """`gvdepth train --bag B --params P --frames 0:5`: the bag's frames as real data (h/θ from the params file)
    beside the recipe's synthetic frames at the recipe's share, initialised from a checkpoint."""
    from conftest import REPO, smoke_config

    from gvdepth_core.inference.checkpoint import read_checkpoint
    from gvdepth_core.training import TrainConfig, finetune_config
    from gvdepth_ros.cli import bag_spec
    from gvdepth_ros.settings import tool_settings

    config = smoke_config(tmp_path, '[{format: synthetic, preset: kitti, count: 2, width: 64, weight: 0.5}]')
    # a recipe with copy-paste (the bundled one's): a bag has no labelled objects, so the fine-tune goes without
    config.write_text(config.read_text() + "copy_paste: {probability: 0.5}\nsky_replacement: 0.3\n")
    params = tmp_path / "mine.yaml"
    params.write_text("gvdepth_node:\n  ros__parameters:\n    camera_height: 1.7\n    camera_pitch: -0.01\n")
    bag = str(REPO / "bags" / "sample_synthetic")
    cfg = finetune_config(TrainConfig.load(config), bag_spec([bag], tool_settings(params), "0:5"))
    real, synthetic = cfg.data
    assert real == {"format": "bag", "paths": [bag], "height_m": 1.7, "pitch_rad": -0.01, "use_projection": False,
                    "frames": [0, 5], "weight": 1.0}
    assert synthetic["format"] == "synthetic" and synthetic["weight"] == 0.5
    assert cfg.copy_paste is None and cfg.sky_replacement == 0.3
    assert main(["train", "--config", str(config), "--bag", bag, "--params", str(params), "--frames", "0:5",
                 "--init", str(tiny_checkpoint), "--steps", "1", "--out-dir", str(tmp_path / "tuned")]) == 0
    saved = read_checkpoint(tmp_path / "tuned" / "last.pt")["extra"]["train_config"]
    assert saved["data"][0]["format"] == "bag" and saved["data"][0]["height_m"] == 1.7


def test_replay_flags_override_the_params_file(tmp_path, tiny_checkpoint):
    """`--params P --camera-pitch X`: the flag wins; without it the file's value; without both, the node's default."""
    from conftest import REPO

    params = tmp_path / "mine.yaml"
    params.write_text("gvdepth_node:\n  ros__parameters:\n    camera_height: 1.7\n    camera_pitch: -0.01\n")
    bag = str(REPO / "bags" / "sample_synthetic")

    def pitches(*extra: str) -> set[float]:
        out = tmp_path / f"replay{len(list(tmp_path.iterdir()))}.json"
        assert main(["replay", bag, "--checkpoint", str(tiny_checkpoint), "--backend", "torch", "--json", str(out),
                     *extra]) == 0
        return {round(f["pitch_rad"], 6) for f in json.loads(out.read_text())["per_frame"]}
    assert pitches("--params", str(params), "--camera-pitch", "0.02") == {0.02}
    assert pitches("--params", str(params)) == {-0.01}
    assert pitches() == {0.0}


# A params-file value, a different flag value, and the ReplayOptions field each node parameter becomes.
TOOL_CASES = {"camera_height": (1.7, 2.1, "height_m"), "camera_pitch": (-0.01, 0.02, "pitch_rad"),
              "use_projection_matrix": (True, False, "use_projection"), "odometry_timeout": (0.8, 0.2, "odometry_timeout_s"),
              "odometry_rest_pitch": (0.03, -0.04, "odometry_rest_pitch"),
              "odometry_rest_from_first": (False, True, None), "odometry_max_pitch_change": (0.1, 0.3, "odometry_max_pitch_change"),
              "sync_slop": (0.01, 0.05, "sync_slop"), "depth_max_relative_uncertainty": (0.3, 0.5, "depth_max_relative_uncertainty"),
              # the obstacle scan's settings: ReplayOptions.scan (a ScanConfig) and scan_frame_id
              "scan_min_height": (0.3, 0.25, None), "scan_max_height": (2.5, 1.5, None),
              "scan_angle_increment": (0.005, 0.01, None), "scan_range_min": (0.5, 0.4, None),
              "scan_range_max": (30.0, 50.0, None), "scan_frame_id": ("ground", "base_scan", "scan_frame_id"),
              "ground_frame": ("base_footprint", "base_link", "ground_frame"),
              "rectified_input": (True, False, "rectified_input"),
              # temporal: ReplayOptions.temporal (a FilterConfig, None when off) and ego_motion
              "temporal": (True, False, None), "ego_motion": ("visual", "odom", "ego_motion"),
              "temporal_min_baseline": (0.5, 0.4, None), "temporal_reset_sigmas": (4.0, 6.0, None),
              "temporal_max_gap": (1.0, 0.3, None)}


def flag_args(name: str, value) -> list[str]:
    flag = "--" + name.replace("_", "-")
    if isinstance(value, bool):
        return [flag if value else "--no-" + flag[2:]]
    return [flag, str(value)]


@pytest.mark.parametrize("command", ["replay", "evaluate", "calibrate", "train"])
def test_every_tool_takes_the_nodes_settings_with_explicit_flags_winning_over_the_params_file(tmp_path, command):
    """One settings source: each node parameter a tool applies, from the params file, overridden by its flag of the
    same name, else the node's default; replay's options follow them as the node does."""
    from gvdepth_ros.bags.replay import ReplayOptions
    from gvdepth_ros.cli import _settings, build_parser
    from gvdepth_ros.settings import CAMERA_PARAMETERS, SPECS, TOOL_PARAMETERS

    params = tmp_path / "mine.yaml"
    names = TOOL_PARAMETERS if command == "replay" else CAMERA_PARAMETERS
    params.write_text("gvdepth_node:\n  ros__parameters:\n" + "".join(f"    {n}: {TOOL_CASES[n][0]}\n" for n in names))
    positional = {"replay": ["bag"], "evaluate": ["--data", "bag"], "calibrate": ["bag"], "train": ["--bag", "bag"]}[command]
    parse = lambda *extra: _settings(build_parser().parse_args([command, *positional, *extra]))
    defaults, from_file = parse(), parse("--params", str(params))
    for name in names:
        in_file, in_flag, _ = TOOL_CASES[name]
        flagged = parse("--params", str(params), *flag_args(name, in_flag))
        assert (getattr(defaults, name), getattr(from_file, name), getattr(flagged, name)) == \
            (SPECS[name].default, in_file, in_flag), name
        others = [n for n in names if n != name]
        assert all(getattr(flagged, n) == getattr(from_file, n) for n in others), name
    if command != "replay":
        return
    for name in names:
        in_file, in_flag, field = TOOL_CASES[name]
        options = ReplayOptions.from_settings(parse("--params", str(params), *flag_args(name, in_flag)))
        if field is not None:  # (the file's odometry_rest_from_first is false, so the rest pitch is the one given)
            assert getattr(options, field) == in_flag, name
    # the filter's settings reach its config (the file turns temporal on); off, there is none
    filtered = ReplayOptions.from_settings(parse("--params", str(params), "--temporal-reset-sigmas", "6"))
    assert (filtered.temporal.reset_sigmas, filtered.temporal.max_gap_s, filtered.temporal.stereo.min_baseline_m) == (6.0, 1.0, 0.5)
    assert ReplayOptions.from_settings(parse("--params", str(params), "--no-temporal")).temporal is None
    # the rest pitch is the first odometry message's unless odometry_rest_from_first is false
    assert ReplayOptions.from_settings(parse("--params", str(params), "--odometry-rest-from-first")).odometry_rest_pitch is None
    with pytest.raises(ValueError, match="--camera-height: camera_height=50.0 is outside"):
        parse("--camera-height", "50")


def test_replay_applies_the_params_files_odometry_options_as_the_node_does(tmp_path, tiny_checkpoint):
    from conftest import REPO

    bag = str(REPO / "bags" / "sample_synthetic")

    def pitches(text: str) -> list[float]:
        params, out = tmp_path / "p.yaml", tmp_path / "r.json"
        params.write_text("gvdepth_node:\n  ros__parameters:\n" + text)
        assert main(["replay", bag, "--checkpoint", str(tiny_checkpoint), "--backend", "torch", "--params", str(params),
                     "--odom-topic", "/odom", "--json", str(out)]) == 0
        return [f["pitch_rad"] for f in sorted(json.loads(out.read_text())["per_frame"], key=lambda f: f["stamp"])]
    from_first = pitches("    camera_pitch: -0.01\n")
    given = pitches("    camera_pitch: -0.01\n    odometry_rest_from_first: false\n    odometry_rest_pitch: 0.02\n")
    offsets = {round(b - a, 9) for a, b in zip(from_first, given)}
    assert len(offsets) == 1 and offsets != {0.0}  # the rest pitch moves every frame by the same amount
