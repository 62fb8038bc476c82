# The two set-up commands: `make demo` and `make test`. Both create or update .venv first.
VENV   ?= .venv
PYTHON ?= python3
PY      = $(VENV)/bin/python
STAMP   = $(VENV)/.installed
PYTEST_ARGS ?=

.PHONY: venv demo test test-all bench init-model baseline-model bundled-model candidate-model long-run long-run-model long-run-state stereo-long-state stereo-long-run screened-long-run screened-long-final stereo-long-final stereo-long-model screened-long-model screened-long-state screened-tall-run screened-tall-state screened-tall-final sky360-run sky360-final clean

venv: $(STAMP)

$(STAMP): requirements.txt setup.py setup.cfg package.xml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV) || { echo "cannot create a venv: on Debian, apt-get install python3-venv"; exit 1; }
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements.txt
	$(PY) -m pip install -q --no-deps --no-build-isolation -e .
	@touch $(STAMP)

# The main job: replay the sample bag, score depth against its LiDAR, write the report, plots and an output bag.
demo: venv
	rm -rf out/demo
	$(VENV)/bin/gvdepth replay bags/sample_synthetic --params params/kitti.yaml --odom-topic /odom \
		--out out/demo --write-bag out/demo/gvdepth_output --brief

# Default suite: everything but the tests marked slow (see pytest.ini).
test: venv
	$(PY) -m pytest -m "not slow" $(PYTEST_ARGS) test

# Everything, including the colcon build and other slow checks.
test-all: venv
	$(PY) -m pytest $(PYTEST_ARGS) test

# The bundled model's initialisation (the synthetic-only demo model), from git history: only the bundled model is
# kept in the tree. Needed to retrain it (configs/gvdepth_lite0_kitti_real.yaml).
init-model:
	mkdir -p out/init
	git show 8529263:gvdepth_core/models/gvdepth_lite0_synthetic.pt > out/init/gvdepth_lite0_synthetic.pt

# The bundled model this one replaced (gvdepth_lite0_kitti v1), from git history: bench/real_accuracy.py's baseline.
baseline-model:
	mkdir -p out/baseline
	git show e785cba:gvdepth_core/models/gvdepth_lite0_kitti.pt > out/baseline/gvdepth_lite0_kitti_v1.pt

# The bundled model (gvdepth_core/models/MODEL_CARD.md), rebuilt from v1: ~40 min here. Its σ/D gate (0.2) comes
# from docs/results/real_accuracy.md's gate tables.
bundled-model: venv baseline-model
	$(VENV)/bin/gvdepth train --config configs/gvdepth_lite0_kitti_wide_mixed.yaml
	$(PY) bench/model_card.py out/train_wide_mixed/last.pt --bundle gvdepth_core/models/gvdepth_lite0_kitti.pt --gate 0.2 \
		--config configs/gvdepth_lite0_kitti_wide_mixed.yaml

# The earlier candidate (docs/models/gvdepth_lite0_kitti_fit_mixed.md), not kept in the tree: ~35 min here.
candidate-model: venv baseline-model
	$(VENV)/bin/gvdepth train --config configs/gvdepth_lite0_kitti_fit_mixed.yaml
	$(PY) bench/model_card.py out/train_fit_mixed/last.pt --bundle out/candidate/gvdepth_lite0_kitti_fit_mixed.pt \
		--card out/candidate/MODEL_CARD.md --config configs/gvdepth_lite0_kitti_fit_mixed.yaml

# The long video run (configs/gvdepth_lite0_long_video.yaml) and the stereo run
# (configs/gvdepth_lite0_stereo_long.yaml) both ended at step 6000; their final states are in git history only (one
# committed training state at a time: the latest run's, below, is the one in the tree), restored where every
# config and bench looks for them.
LONG_RUN_STATE = runs/gvdepth_lite0_long_video/state.pt
LONG_RUN_FINAL = c93774c2f188c2bd9943d3abaa8ccae927ec2c2e
STEREO_LONG_STATE = runs/gvdepth_lite0_stereo_long/state.pt
STEREO_LONG_STATE_FINAL = 3e967d390e5e77f0927262008ca1c3d096f0fc87
MINUTES ?= 100
# $(call restore,PATH,COMMIT): PATH as committed at COMMIT, unless it is already there
restore = @test -f $(1) || (mkdir -p $(dir $(1)) && git show $(2):$(1) > $(1) && echo "restored $(1)")
long-run-state:
	$(call restore,$(LONG_RUN_STATE),$(LONG_RUN_FINAL))
stereo-long-state:
	$(call restore,$(STEREO_LONG_STATE),$(STEREO_LONG_STATE_FINAL))

# $(call train_session,CONFIG,STATE,OUT_DIR,CURVE_ARGS): one session of a long run: resumes STATE (exactly:
# optimizer, schedule, random state, data order) or starts CONFIG, trains MINUTES (THREADS: its thread count),
# keeps the weights every 100 steps in OUT_DIR for `gvdepth average` (a session's end is one draw of a run that
# still moves), replaces STATE (one file, compact, ~26 MB; commit it at most twice a session: git keeps every
# version) and draws the run's learning curve (bench/learning_curve.py CURVE_ARGS).
define train_session
	$(VENV)/bin/gvdepth train $(if $(wildcard $(2)),--resume $(2),--config $(1)) \
		--for-minutes $(MINUTES) --out-dir $(3) --keep-every 100 $(if $(THREADS),--threads $(THREADS))
	mkdir -p $(dir $(2)) && cp $(3)/last.pt $(2)
	$(PY) bench/learning_curve.py $(2) $(4)
endef

long-run: venv long-run-state
	$(call train_session,configs/gvdepth_lite0_long_video.yaml,$(LONG_RUN_STATE),out/train_long_video,--name long_video)

# The stereo run: the long run continued with the right camera as a view and a ground head.
stereo-long-run: venv long-run-state stereo-long-state
	$(call train_session,configs/gvdepth_lite0_stereo_long.yaml,$(STEREO_LONG_STATE),out/train_stereo_long,--name stereo_long --out docs/results/history/stereo_long_curve)

# The screened run (configs/gvdepth_lite0_screened_long.yaml): the first run's final model continued with the
# LiDAR returns the camera cannot see left out of the labels; it ended at step 2500, its final state in git history.
SCREENED_LONG_STATE = runs/gvdepth_lite0_screened_long/state.pt
screened-long-run: venv stereo-long-final
	$(call train_session,configs/gvdepth_lite0_screened_long.yaml,$(SCREENED_LONG_STATE),out/train_screened_long,--name screened_long --out docs/results/history/screened_long_curve)

# Its final state and its final model (the mean of its weights at steps 2000-2500, gvdepth average; the step files
# are not in git) were committed together, and are in git history only, restored here.
SCREENED_LONG_MODEL = runs/gvdepth_lite0_screened_long/final_mean.pt
SCREENED_LONG_FINAL = 67a7f5cb9ec2d63ac835d9132e6a3e811d7a2565
screened-long-state:
	$(call restore,$(SCREENED_LONG_STATE),$(SCREENED_LONG_FINAL))
screened-long-final:
	$(call restore,$(SCREENED_LONG_MODEL),$(SCREENED_LONG_FINAL))

# Bundled to out/candidate/ with its INT8 calibration, and its card written to docs/models/: the opt-in model of
# README (not the default: the ground rule on sfnd and DDAD).
SCREENED_LONG_NOTE = **Not the default** (v2 stays, \`gvdepth_core/models/gvdepth_lite0_kitti.pt\`): better than v2 and than the stereo run's model on all, obstacles and near obstacles of every held-out set, but its ground misses issue 29's rule (within 1.3x, or 0.02 above, the analytic h/θ depth) on sfnd (0.076 against 0.037) and DDAD (0.075 against 0.066; v2 0.050); its obstacle scan is better on the KITTI drives and worse on kitti_depth_gt (range A.Rel 0.311 against 0.237) and DDAD (25.2% phantom bearings against 1.0%: its sky at the image's top). Issue 29's second run: the first run's final model continued for 2500 steps with the LiDAR returns the camera cannot see left out of the labels. Opt in: \`-p checkpoint:=out/candidate/gvdepth_lite0_screened_long.pt\` for the node, \`--checkpoint\` on the CLI.
screened-long-model: venv screened-long-final
	$(PY) bench/model_card.py $(SCREENED_LONG_MODEL) --bundle out/candidate/gvdepth_lite0_screened_long.pt \
		--card docs/models/gvdepth_lite0_screened_long.md --results docs/results/screened_long_accuracy.json \
		--config configs/gvdepth_lite0_screened_long.yaml --title "candidate model" \
		--note "$(SCREENED_LONG_NOTE)" \
		--reproduce "$$(printf '%s\n' 'make stereo-long-final    # the first run'"'"'s final model, where this run starts' \
			'make screened-long-run MINUTES=130    # resumes the committed state; two sessions reached step 2500' \
			'gvdepth average $$(ls out/train_screened_long/step00*.pt | tail -6) --out $(SCREENED_LONG_MODEL)    # steps 2000-2500; make screened-long-final restores the one scored here' \
			'make screened-long-model')"
	$(VENV)/bin/gvdepth quantize out/candidate/gvdepth_lite0_screened_long.pt    # the node's INT8 backend

# The long run's model (docs/models/gvdepth_lite0_long_video.md; not the default: DDAD's ground), from its committed
# final state: fp16, no optimizer, 8.7 MB, to out/candidate/, with its INT8 calibration.
long-run-model: venv long-run-state
	$(PY) bench/model_card.py $(LONG_RUN_STATE) --bundle out/candidate/gvdepth_lite0_long_video.pt \
		--card out/candidate/MODEL_CARD.md --results docs/results/history/long_run_accuracy.json \
		--config configs/gvdepth_lite0_long_video.yaml --title "candidate model"
	$(VENV)/bin/gvdepth quantize out/candidate/gvdepth_lite0_long_video.pt    # the node's INT8 backend

# The stereo run's final model (docs/models/gvdepth_lite0_stereo_long.md; not the default: the ground rule on sfnd
# and DDAD): the mean of its weights at steps 5400-6000 (8.8 MB; the step files are not in git), in git history
# only (the tree keeps one training state), restored by stereo-long-final and bundled to out/candidate/ with its
# INT8 calibration.
STEREO_LONG_MODEL = runs/gvdepth_lite0_stereo_long/final_mean.pt
STEREO_LONG_FINAL = 92bbba8481a755e6ac352891cf997e5734debb14
stereo-long-final:
	$(call restore,$(STEREO_LONG_MODEL),$(STEREO_LONG_FINAL))

stereo-long-model: venv stereo-long-final
	$(PY) bench/model_card.py $(STEREO_LONG_MODEL) --bundle out/candidate/gvdepth_lite0_stereo_long.pt \
		--card out/candidate/MODEL_CARD_stereo_long.md --results docs/results/history/stereo_long_accuracy.json \
		--config configs/gvdepth_lite0_stereo_long.yaml --title "candidate model" \
		--note "**Not the default** (v2 stays, \`gvdepth_core/models/gvdepth_lite0_kitti.pt\`): better than v2 on all, obstacles and near obstacles of every held-out set, but its ground misses issue 29's rule (within 1.3x, or 0.02 above, the analytic h/θ depth) on sfnd and DDAD, and on DDAD it is worse than v2's (docs/results/history/ground_head.md); its obstacle scan is better on the KITTI drives and worse on kitti_depth_gt (range A.Rel 0.338 against 0.237) and DDAD (20.9% phantom bearings against 1.0%). Issue 29's run: the long run continued for 6000 steps (9.0 h on this CPU over five sessions) with drive 0005's right camera as a view and a ground head. Opt in: \`-p checkpoint:=out/candidate/gvdepth_lite0_stereo_long.pt\` for the node, \`--checkpoint\` on the CLI." \
		--reproduce "$$(printf '%s\n' 'make stereo-long-run MINUTES=130    # resumes the committed state; five sessions reached step 6000' \
			'gvdepth average $$(ls out/train_stereo_long/step00*.pt | tail -7) --out $(STEREO_LONG_MODEL)    # steps 5400-6000; make stereo-long-final restores the one scored here' \
			'make stereo-long-model')"
	$(VENV)/bin/gvdepth quantize out/candidate/gvdepth_lite0_stereo_long.pt    # the node's INT8 backend

# The screened-tall run (configs/gvdepth_lite0_screened_tall_long.yaml): the second run's final model continued with
# the screen looking 8 rows above a return instead of 4.
# It ended at step 1500; its final state is in git history (the tree keeps the newest run's), restored here.
SCREENED_TALL_STATE = runs/gvdepth_lite0_screened_tall_long/state.pt
SCREENED_TALL_STATE_FINAL = 8b4569913319e456e1f14ee64f1d005557878000
screened-tall-state:
	$(call restore,$(SCREENED_TALL_STATE),$(SCREENED_TALL_STATE_FINAL))
screened-tall-run: venv screened-long-final
	$(call train_session,configs/gvdepth_lite0_screened_tall_long.yaml,$(SCREENED_TALL_STATE),out/train_screened_tall_long,--name screened_tall_long --out docs/results/history/screened_tall_long_curve)

# Its final model: the mean of its weights at steps 1200-1500 (gvdepth average), in git history only, restored here.
SCREENED_TALL_MODEL = runs/gvdepth_lite0_screened_tall_long/final_mean.pt
SCREENED_TALL_FINAL = 8b4569913319e456e1f14ee64f1d005557878000
screened-tall-final:
	$(call restore,$(SCREENED_TALL_MODEL),$(SCREENED_TALL_FINAL))

# The sky and KITTI-360 run (configs/gvdepth_lite0_sky360.yaml): the third run's final model continued with KITTI-360, a
# stronger sky term and raised mountings; its state is the one in the tree (resumes exactly).
SKY360_STATE = runs/gvdepth_lite0_sky360/state.pt
sky360-run: venv screened-tall-final
	$(call train_session,configs/gvdepth_lite0_sky360.yaml,$(SKY360_STATE),out/train_sky360,--name sky360 --out docs/results/sky360_curve)

# Its final model: the mean of its weights at steps 1200-1500 (gvdepth average), in git history only, restored here.
SKY360_MODEL = runs/gvdepth_lite0_sky360/final_mean.pt
SKY360_FINAL = e558a91688db0901d08780212a44bfe236cac116
sky360-final:
	$(call restore,$(SKY360_MODEL),$(SKY360_FINAL))

bench: venv
	$(VENV)/bin/gvdepth bench-model --json out/bench_model.json

clean:
	rm -rf out build install log .pytest_cache
