import json

import numpy as np
import pytest

from conftest import smoke_config
from gvdepth_core.data.synthetic import SyntheticWorld
from gvdepth_core.evaluation.evaluate import evaluate, write_evaluation
from gvdepth_core.inference.predictor import Predictor
from gvdepth_ros.cli import main

KEYS = {"abs_rel", "sq_rel", "rmse", "rmse_log", "silog", "a1", "a2", "a3"}


def test_evaluate_reports_every_cue_in_the_replay_shape(tmp_path, tiny_checkpoint):
    summary, board = evaluate(Predictor(tiny_checkpoint), SyntheticWorld("kitti", 2, width=128))
    assert (summary["frames_total"], summary["frames_scored"]) == (2, 2)
    assert set(summary["metrics"]) == {"fused", "focal", "vertical"}
    for cue in summary["metrics"].values():
        assert set(cue) == KEYS and all(np.isfinite(list(cue.values())))
    paths = write_evaluation(summary, board, tmp_path, "test")
    assert json.loads(paths["metrics"].read_text())["frames_scored"] == 2
    for name in ("report", "error_vs_depth", "sigma_vs_error", "preview"):
        assert paths[name].stat().st_size > 100


def test_a_perfect_prediction_scores_perfectly(tiny_checkpoint):
    class Oracle(Predictor):
        def predict(self, image, camera, encoding="rgb8"):
            pred = super().predict(image, camera, encoding)
            pred.depth = self.truth.copy()
            return pred

    world = SyntheticWorld("waymo", 1, width=96)
    oracle = Oracle(tiny_checkpoint)
    oracle.truth = world[0].depth
    summary, _ = evaluate(oracle, world)
    assert summary["metrics"]["fused"]["abs_rel"] == pytest.approx(0.0, abs=1e-6)
    assert summary["metrics"]["fused"]["a1"] == 1.0


def test_cli_train_then_evaluate_on_kitti(tmp_path, kitti_object):
    config = smoke_config(tmp_path, "[{format: synthetic, preset: kitti, count: 2, width: 96}]")
    assert main(["train", "--config", str(config)]) == 0
    out = tmp_path / "eval.json"
    assert main(["evaluate", "--checkpoint", str(tmp_path / "run" / "last.pt"), "--data", f"kitti-object:{kitti_object}",
                 "--inference-height", "96", "--threads", "1", "--json", str(out)]) == 0
    summary = json.loads(out.read_text())
    assert summary["frames_total"] == 12 and summary["frames_scored"] == 12
