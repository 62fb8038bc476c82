"""bench/model_card.py: what a card says about how its model was trained, for a run's checkpoint and an average."""

from conftest import load_bench

def test_a_run_checkpoint_gives_its_steps_and_time():
    bench = load_bench("model_card")
    assert bench.describe_training({"step": 6000, "training_wall_time_s": 9.04 * 3600}, {"steps": 6000}) == \
        "6000 steps, 9.0 h"
    assert bench.describe_training({"step": 400, "training_wall_time_s": 570.0}, {"steps": 400}) == "400 steps, 10 min"
    assert bench.describe_training({"step": 400}, {"steps": 400}) == "400 steps"


def test_an_average_says_which_steps_it_is_the_mean_of():
    bench = load_bench("model_card")
    extra = {"averaged_from": [{"file": f"step{s:06d}.pt", "step": s} for s in (5600, 5400, 6000)]}
    # no step of its own: the card must not claim one (nor a training time it does not carry)
    assert bench.describe_training(extra, {"steps": 6000}) == \
        "the mean of its weights at steps 5400-6000 (3 checkpoints, `gvdepth average`) of a 6000-step run"
