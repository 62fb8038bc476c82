#!/usr/bin/env python3
"""What each training choice buys: fine-tunes of one recipe with one choice changed, all from the same
checkpoint with the same seed and step budget, scored by their training fit and on held-out real frames.

    python bench/ablations.py --suite candidates --steps 250          # issue 16's recipe candidates
    python bench/ablations.py --suite candidates --only candidate,copy_paste
    python bench/ablations.py --suite ablations --steps 150           # the v1 recipe's ablations (make init-model)

Suites (configs as data: a base config and, per variant, what changes):
- ``candidates`` -> docs/results/recipe_candidates.{md,json}: base configs/gvdepth_lite0_kitti_obstacles.yaml
- ``fit`` -> docs/results/recipe_fit.{md,json}: base configs/gvdepth_lite0_kitti_fit.yaml (the fit recipe)
- ``ablations`` -> docs/results/ablations.{md,json}: base configs/gvdepth_lite0_kitti_real.yaml (the v1 recipe)
- ``video`` -> docs/results/video_ablations.{md,json}: base configs/gvdepth_lite0_long_video.yaml (the long run's
  recipe, from v2): what each part of the view-synthesis loss buys, scored on the city drive's held-out frames
  90-109 with their photometric error (whole image, above the LiDAR's top row) and TAE. The switches do not change
  the random draws, so these variants see the very same batches
- ``finish`` -> docs/results/finish_probes.{md,json}: the same recipe continued from the long run's state
  (runs/gvdepth_lite0_long_video/state.pt, or ``--init``) at a finishing learning rate, against what could give
  the fused ground back on another vehicle's camera (DDAD): a term on the fused depth's ground offset, and
  synthetic cameras mounted at other heights
- ``stereo`` -> docs/results/stereo_probes.{md,json}: the same, from the long run's final state, with issue 29's
  signals: the right camera as a view, SGM labels, both, rotation homographies of the real frames and re-rendering
  them at other mounting heights
- ``final_model`` -> docs/results/final_model_probes.{md,json}: the stereo long run's recipe continued from its final
  model, with views narrower than the image (another camera's aspect ratio) or photometric augmentation (another
  camera's colours), each at two or three seeds (the spread between them is one probe's noise)
- ``scales`` -> docs/results/scale_probes.{md,json}: the second run's recipe continued from the opt-in candidate
  (its final model), with views at more image scales than its 160-224 rows of 0.85-1 crops; the held-out sets are
  also scored at 128 / 256 / native rows, for the spread of the fused A.Rel over input sizes

Scored at 192 rows (see real_accuracy.py): fused A.Rel overall and on obstacles and near obstacles of
kitti_raw_later, kitti_depth_gt and ddad_scene_01, the training fit (fused and obstacles on the training frames),
the ground against the analytic depth and the real sky published. Short runs measure early training: compare
differences against the noise of one run (the spread between the sets).
"""
from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from pathlib import Path

import yaml

from provenance import head_commit
from real_accuracy import HEIGHTS, REPO, region, score, validation_sets

from gvdepth_core.model.network import WIDTHS
from gvdepth_core.training import TrainConfig, train


def synthetic_share(config: dict, per_real: float) -> dict:
    """The config with its synthetic weights scaled so that ``per_real`` synthetic samples are drawn per real one."""
    weight = (lambda d: float(d.get("weight", 1.0)))
    real = sum(weight(d) for d in config["data"] if d["format"] != "synthetic")
    synthetic = sum(weight(d) for d in config["data"] if d["format"] == "synthetic")
    scale = per_real * real / synthetic
    return {**config, "data": [{**d, "weight": weight(d) * scale} if d["format"] == "synthetic" else d
                               for d in config["data"]]}


def wide(config: dict) -> dict:
    """The config with the wide decoder and cue UNets (an init with default widths is widened at the start)."""
    return {**config, "model": {**config.get("model", {}), **{k: list(v) for k, v in WIDTHS["wide"].items()}}}


def with_losses(config: dict, **weights: float) -> dict:
    return {**config, "loss_weights": {**config["loss_weights"], **weights}}


def with_view_synthesis(config: dict, **switches) -> dict:
    return {**config, "view_synthesis": {**(config.get("view_synthesis") or {}), **switches}}


def finishing(config: dict) -> dict:
    """The config continued from the long run's state at a finishing learning rate (the schedule's second half)."""
    return {**config, "init": str(LONG_RUN_STATE.relative_to(REPO)), "lr": 5.0e-5, "lr_end": 1.0e-6}


def with_stereo(config: dict, **signals: bool) -> dict:
    """The config's city drive 0005 entry (the drive with a right camera) with the stereo signals on."""
    return {**config, "data": [{**d, "stereo": signals} if "drive_0005" in str(d.get("drive", "")) else d
                               for d in config["data"]]}


def with_height_jitter(config: dict, metres: float) -> dict:
    """The config's synthetic cameras mounted at heights drawn within ``metres`` of each preset's."""
    return {**config, "data": [{**d, "height_jitter_m": metres} if d["format"] == "synthetic" else d
                               for d in config["data"]]}


def with_height_change(config: dict, change_m: tuple[float, float]) -> dict:
    """The finishing recipe with drive 0005's frames (the drive with a right camera) re-rendered at other mounting
    heights, half of them."""
    return {**with_stereo(finishing(config), surfaces=True), "height_change_m": list(change_m),
            "height_change_probability": 0.5}


def continued(config: dict, init: Path) -> dict:
    """The recipe continued from the model ``init`` at a finishing learning rate (1e-5 -> 1e-6): what a change buys
    that model, not a mid-run state."""
    return {**config, "init": str(init.relative_to(REPO)), "lr": 1.0e-5, "lr_end": 1.0e-6}


def from_final_model(config: dict) -> dict:
    """The stereo long run's recipe continued from its final model (`make stereo-long-final`)."""
    return continued(config, STEREO_LONG_FINAL)


def from_candidate(config: dict) -> dict:
    """The second run's recipe continued from its final model, README's opt-in candidate (`make
    screened-long-final`)."""
    return continued(config, SCREENED_LONG_FINAL)


def with_hidden_returns_dropped(config: dict, **window: int) -> dict:
    """The recipe with every LiDAR entry's hidden returns left out of its labels (the synthetic frames are rendered,
    and have none), looked for within ``window`` (window_px, rows_above_px; default: scoring.hidden_returns')."""
    screen = window or True
    return {**config, "data": [d if d["format"] == "synthetic" else {**d, "drop_hidden_returns": screen}
                               for d in config["data"]]}


def at_seeds(variants: dict, seeds: dict[str, tuple[int, ...]]) -> dict:
    """``variants`` plus, for each name in ``seeds``, the same change at each other seed (other batches): how far
    one draw moves a probe."""
    extra = {f"{name}_seed{seed}": (f"{name}, seed {seed}",
                                    lambda c, change=variants[name][1], seed=seed: {**change(c), "seed": seed})
             for name, names_seeds in seeds.items() for seed in names_seeds}
    return {**variants, **extra}


V1_RECIPE = REPO / "configs" / "gvdepth_lite0_kitti_real.yaml"
STEREO_LONG_FINAL = REPO / "runs" / "gvdepth_lite0_stereo_long" / "final_mean.pt"
LONG_RUN_STATE = REPO / "runs" / "gvdepth_lite0_long_video" / "state.pt"
SCREENED_LONG_FINAL = REPO / "runs" / "gvdepth_lite0_screened_long" / "final_mean.pt"
#: suite -> (base config, output, variants: name -> (what it changes, the change as a function of a config dict))
SUITES = {
    "candidates": (REPO / "configs" / "gvdepth_lite0_kitti_obstacles.yaml", "recipe_candidates", {
        "candidate": ("the candidate recipe (band 160-224, crops 0.75-1, obstacle term, real sky, ground fusion)",
                      lambda c: c),
        "v1_recipe": ("the v1 recipe continued (band 96-384, crops 0.4-1, full photometric, no obstacle term or real sky)",
                      lambda c: {**yaml.safe_load(V1_RECIPE.read_text()), "init": c["init"], "threads": c["threads"]}),
        "copy_paste": ("+ geometry-aware copy-paste of the labelled kitti_object cars and people (p 0.5, up to 3)",
                       lambda c: {**c, "copy_paste": {"probability": 0.5, "max_objects": 3}}),
        "sky_replacement": ("+ a labelled sky painted over the top no LiDAR return describes, on 30% of real samples",
                            lambda c: {**c, "sky_replacement": 0.3}),
        "no_obstacle_term": ("no obstacle loss term", lambda c: with_losses(c, obstacle=0.0)),
        "obstacle_x3": ("obstacle loss term weighted 3 (not 1)", lambda c: with_losses(c, obstacle=3.0)),
        "no_real_sky": ("no sky label on real frames", lambda c: {**c, "real_sky": False}),
        "fit_only": ("fixed 192 rows, no crops, flips, photometric changes or synthetic frames (the issue's fit probe)",
                     lambda c: {**c, "height_range": [192, 192], "crop_range": [1.0, 1.0], "flip": False,
                                "photometric": None, "real_sky": False,
                                "data": [d for d in c["data"] if d["format"] != "synthetic"]}),
        "lr_half": ("learning rate 1e-4 (not 2e-4)", lambda c: {**c, "lr": 1.0e-4}),
    }),
    "fit": (REPO / "configs" / "gvdepth_lite0_kitti_fit.yaml", "recipe_fit", {
        "fit": ("the fit recipe (192 rows, no crops, flips, photometric or synthetic; obstacle term, real sky, "
                "sky replacement 0.5)", lambda c: c),
        "ground_term": ("+ the ground term (weight 1): the vertical cue's offset on GT ground pixels",
                        lambda c: with_losses(c, ground=1.0)),
        "fraction_cy": ("the sigmoid-fraction C_Y (from the own row to the near bound, starting at 2%)",
                        lambda c: {**c, "model": {**c.get("model", {}), "vertical_row": "fraction"}}),
        "fraction_ground": ("the sigmoid-fraction C_Y and the ground term",
                            lambda c: with_losses({**c, "model": {**c.get("model", {}), "vertical_row": "fraction"}},
                                                  ground=1.0)),
        "copy_paste": ("+ geometry-aware copy-paste (p 0.3, up to 3 objects)",
                       lambda c: {**c, "copy_paste": {"probability": 0.3, "max_objects": 3}}),
        "wide": ("decoder 128/96/48 wide at strides 16-4 (not 64/48/32) and cue UNets 32/64/128 at strides 4-16 (not "
                 "16/16/32), widened from v1 so that it starts computing what v1 does; stride 2 unchanged",
                 lambda c: wide(c)),
        "wide_copy_paste": ("the wide variant + geometry-aware copy-paste (p 0.3, up to 3 objects): does pasting real "
                            "cars and people at other depths help the width place near obstacles?",
                            lambda c: {**wide(c), "copy_paste": {"probability": 0.3, "max_objects": 3}}),
    }),
    "ablations": (V1_RECIPE, "ablations", {
        "full": ("the bundled model's recipe", lambda c: c),
        "no_synthetic": ("real frames only (no synthetic mix)",
                         lambda c: {**c, "data": [d for d in c["data"] if d["format"] != "synthetic"]}),
        "synthetic_5x": ("five synthetic frames per real one", lambda c: synthetic_share(c, 5.0)),
        "no_photometric": ("no photometric augmentation", lambda c: {**c, "photometric": None}),
        "no_flip": ("no horizontal flips", lambda c: {**c, "flip": False}),
        "encoder_lr_1": ("encoder at the full learning rate (scale 1.0, not 0.5)", lambda c: {**c, "encoder_lr_scale": 1.0}),
        "absolute_cy": ("the absolute C_Y sigmoid instead of the relative offset",
                        lambda c: {**c, "model": {**c.get("model", {}), "vertical_row": "absolute"}}),
        "narrow_band": ("the old band: 96-160 rows, crops 0.6-1.0", lambda c: {**c, "height_range": [96, 160],
                                                                               "crop_range": [0.6, 1.0]}),
    }),
    "video": (REPO / "configs" / "gvdepth_lite0_long_video.yaml", "video_ablations", {
        "full": ("the long run's recipe: photo (SSIM + L1, per-pixel minimum over t±1, auto-masking) above the LiDAR's "
                 "top row, smoothness 0.001", lambda c: c),
        "no_video": ("no view synthesis (photo 0, smooth 0): the LiDAR terms alone", lambda c: with_losses(c, photo=0.0, smooth=0.0)),
        "no_automask": ("no auto-masking (pixels a neighbour explains unwarped are kept)",
                        lambda c: with_view_synthesis(c, automask=False)),
        "mean_over_sources": ("the mean over t-1 and t+1 instead of the per-pixel minimum",
                              lambda c: with_view_synthesis(c, minimum=False)),
        "l1_only": ("L1 alone (no SSIM)", lambda c: with_view_synthesis(c, ssim_weight=0.0)),
        "no_smooth": ("no edge-aware smoothness", lambda c: with_losses(c, smooth=0.0)),
        "photo_everywhere": ("the photometric term on every pixel, not only above the LiDAR",
                             lambda c: {**c, "photo_region": "all"}),
    }),
    "finish": (REPO / "configs" / "gvdepth_lite0_long_video.yaml", "finish_probes", {
        "continue": ("the long run's recipe continued (lr 5e-5 -> 1e-6)", lambda c: finishing(c)),
        "ground_fused": ("+ the fused depth's ground offset (ground_fused 2, beside the vertical cue's ground 2)",
                         lambda c: with_losses(finishing(c), ground_fused=2.0)),
        "height_jitter": ("synthetic cameras mounted within ±0.4 m of each preset's height (kitti 1.26-2.06 m, "
                          "waymo 1.75-2.55 m)", lambda c: with_height_jitter(finishing(c), 0.4)),
        "ground_sigma": ("+ softplus(log σ_Y - log σ_F) on GT ground pixels (ground_sigma 1): the fusion told to prefer "
                         "the vertical cue on the ground", lambda c: with_losses(finishing(c), ground_sigma=1.0)),
        "cue_preference": ("ground_sigma 1 and its mirror on GT obstacle pixels, softplus(log σ_F - log σ_Y) "
                           "(obstacle_sigma 1): the vertical cue preferred on the ground, the focal cue on obstacles",
                           lambda c: with_losses(finishing(c), ground_sigma=1.0, obstacle_sigma=1.0)),
    }),
    # issue 29: the new signals, each from the long run's state (its final step) as the finish probes were from step
    # 4635; "continue" is the baseline, the same batches where a variant changes nothing else
    "stereo": (REPO / "configs" / "gvdepth_lite0_long_video.yaml", "stereo_probes", {
        "continue": ("the long run's recipe continued (lr 5e-5 -> 1e-6): the baseline", lambda c: finishing(c)),
        "stereo_views": ("+ the right camera as a view (left-right view synthesis at the 0.53 m baseline, the video's "
                         "photometric terms), drive 0005 frames 0-89", lambda c: with_stereo(finishing(c), views=True)),
        "stereo_labels": ("+ SGM depth (left-right check, confidence >= 0.5) where the LiDAR is empty, as labels",
                          lambda c: with_stereo(finishing(c), labels=True)),
        "stereo_both": ("+ both", lambda c: with_stereo(finishing(c), views=True, labels=True)),
        "rotation": ("real frames seen at another pitch (±2°) and roll (±1°) by rotation homographies, half of them",
                     lambda c: {**finishing(c), "rotation_deg": [2.0, 1.0], "rotation_probability": 0.5}),
        "rotation_pitch": ("real frames seen at another pitch (±2°), no roll, half of them: the ground stays level, "
                           "as the vertical cue's h/θ assumes", lambda c: {**finishing(c), "rotation_deg": [2.0, 0.0],
                                                                          "rotation_probability": 0.5}),
        "height": ("drive 0005's frames re-rendered from a camera mounted 0.4 m lower to 0.3 m higher (LiDAR with SGM "
                   "and the gaps between scan lines as the surface; what the new mounting sees that the old one did "
                   "not is masked), half of them", lambda c: with_height_change(c, (-0.4, 0.3))),
        "height_pitch": ("both other mountings: the heights above and the pitches of rotation_pitch (±2°, every real "
                         "frame, half of them)", lambda c: {**with_height_change(c, (-0.4, 0.3)),
                                                             "rotation_deg": [2.0, 0.0], "rotation_probability": 0.5}),
    }),
    # what could close DDAD's gap, from the model of record: narrower views (training sees KITTI's 3.3:1 frames only
    # whole-width, DDAD's image is 1.6:1; a central 1.6:1 crop of the city's held-out frames, predicted from the crop
    # alone, is 7-10% worse on its pixels than from the whole frame) and another camera's colours
    "final_model": (REPO / "configs" / "gvdepth_lite0_stereo_long.yaml", "final_model_probes", at_seeds({
        "continue": ("the stereo long run's recipe continued from its final model (lr 1e-5 -> 1e-6): the baseline",
                     lambda c: from_final_model(c)),
        "narrow": ("+ views 0.45-1 of the image's aspect ratio per micro-batch (KITTI's 3.3:1 down to 1.5:1)",
                   lambda c: {**from_final_model(c), "aspect_range": [0.45, 1.0]}),
        # another camera's colours and sharpness (DDAD shrinks 6x to the network, KITTI 2x): the recipe has none
        "colour": ("+ photometric augmentation (PhotometricConfig's defaults: brightness, contrast, saturation, gamma, "
                   "blur, noise, JPEG; each view on its own)", lambda c: {**from_final_model(c), "photometric": {}}),
        # the city's near-obstacle error is on objects' top edges, at the background's depth: where a raw LiDAR
        # projection labels a car's roof line with the road seen over it
        "screened": ("+ the LiDAR returns the camera cannot see left out of the labels (drop_hidden_returns on "
                     "every LiDAR entry)", lambda c: with_hidden_returns_dropped(from_final_model(c))),
        "screened_narrow": ("screened and narrow together", lambda c: {
            **with_hidden_returns_dropped(from_final_model(c)), "aspect_range": [0.45, 1.0]}),
        # beside a car the LiDAR, 27 cm behind the camera, sees road the camera does not: on the city's held-out
        # frames SGM stereo disagrees (> 10%) with 52% of the ground returns an 8 px window adds, 3% of those kept
        "screened_wide": ("screened, the nearer return looked for within 8 px instead of 4",
                          lambda c: with_hidden_returns_dropped(from_final_model(c), window_px=8)),
        # the wider window costs the ground (it drops road returns beside cars that stereo confirms); looking only
        # farther up (8 rows above, 4 columns either side) adds the returns stereo disagrees with most (64%)
        "screened_tall": ("screened, the nearer return looked for up to 8 rows above instead of 4 (4 columns either side)",
                          lambda c: with_hidden_returns_dropped(from_final_model(c), rows_above_px=8)),
    }, {"continue": (8, 9), "narrow": (8, 9), "colour": (8,), "screened": (8, 9), "screened_wide": (8, 9),
        "screened_tall": (8, 9)})),
    # the candidate's fused A.Rel on sfnd is 0.088 at 192 rows, 0.181 at 128 and 0.138 at native (its focal cue 0.095
    # -> 0.395): it trained on 0.43-0.70 of KITTI's native scale, and the node lets a user pick any height
    "scales": (REPO / "configs" / "gvdepth_lite0_screened_long.yaml", "scale_probes", at_seeds({
        "continue": ("the second run's recipe continued from its final model (lr 1e-5 -> 1e-6): the baseline",
                     lambda c: from_candidate(c)),
        "crops": ("+ crops 0.45-1 of the image's height (scales 0.43-0.70 of KITTI's native -> 0.43-1.33)",
                  lambda c: {**from_candidate(c), "crop_range": [0.45, 1.0]}),
        "scales": ("+ crops 0.45-1 and views of 128-224 rows (scales 0.34-1.33 of KITTI's native)",
                   lambda c: {**from_candidate(c), "crop_range": [0.45, 1.0], "height_range": [128, 224]}),
    }, {})),
}
TABLE_FORMAT = 2
HELD_OUT = ("kitti_raw_later", "kitti_depth_gt", "ddad_scene_01")
TRAINING = ("train:kitti_raw_0-54", "train:kitti_object")
#: a suite's own held-out and training sets where they are not the defaults above (the first: the video columns')
SUITE_SETS = {"video": (("kitti_city_later", "kitti_raw_later", "kitti_depth_gt", "ddad_scene_01"),
                        ("train:kitti_city_0-89",))}
SUITE_SETS["finish"] = SUITE_SETS["stereo"] = SUITE_SETS["final_model"] = SUITE_SETS["scales"] = SUITE_SETS["video"]
#: suites whose held-out sets are scored at every height of real_accuracy's, not only the table's
SPREAD_SUITES = ("scales",)


def summarise(row: dict) -> dict:
    """What the tables need of one real_accuracy score row."""
    return {"fused": row["fused"]["abs_rel"], "a1": row["fused"]["a1"], "vertical": row["vertical"]["abs_rel"],
            **{f"{r}_{c}": region(row, r, c) for r in ("ground", "obstacles", "near_obstacles")
               for c in ("fused", "analytic", "prior")},
            "sky": row["sky"].get("published_fused", float("nan")),
            "ground_vertical_preferred": (row["regions"].get("vertical_preferred") or {}).get("ground", float("nan")),
            **{k: v for k, v in (row.get("video") or {}).items() if k in VIDEO_COLUMNS}}


#: the video metrics a table shows where its first held-out set has them (photometric error, above the LiDAR, TAE)
VIDEO_COLUMNS = ("photometric", "photometric_above_lidar", "tae")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--suite", choices=sorted(SUITES), default="candidates")
    parser.add_argument("--steps", type=int, default=250)
    parser.add_argument("--only", help="comma list of variants (default: all)")
    parser.add_argument("--height", default="192")
    parser.add_argument("--threads", type=int, default=2, help="scoring threads (default: %(default)s)")
    parser.add_argument("--init", help="start every variant from this checkpoint (default: each variant's own)")
    parser.add_argument("--work", default=str(REPO / "out" / "ablations"))
    parser.add_argument("--out", help="output path without suffix (default: docs/results/<the suite's name>)")
    parser.add_argument("--table-only", action="store_true", help="rewrite the markdown from the stored JSON and notes")
    parser.add_argument("--rescore", action="store_true",
                        help="score the variants' checkpoints already under --work again (after a change to the "
                             "inference code) instead of training them")
    args = parser.parse_args(argv)
    base_path, out_name, variants = SUITES[args.suite]
    args.out = args.out or str(REPO / "docs" / "results" / out_name)
    names = args.only.split(",") if args.only else list(variants)
    unknown = [n for n in names if n not in variants]
    if unknown:
        parser.error(f"unknown variants {unknown}; known: {', '.join(variants)}")
    base = yaml.safe_load(base_path.read_text())
    if not (REPO / base["init"]).is_file():
        parser.error(f"the recipe's init {base['init']} is missing (`make init-model` restores the v1 recipe's, "
                     "`make long-run-state` the long run's)")
    if args.table_only:
        stored = json.loads(Path(args.out).with_suffix(".json").read_text())
        args.steps = next(iter(stored["variants"].values()))["steps"]
        write(stored["variants"], base, base_path, args, stored["commit"])
        return 0
    held_out, training = SUITE_SETS.get(args.suite, (HELD_OUT, TRAINING))
    sets = [s for s in validation_sets(1) if s.name in held_out + training]
    datasets = {s.name: s.build() for s in sets}
    out_json = Path(args.out).with_suffix(".json")
    stored = json.loads(out_json.read_text()) if out_json.is_file() else {}
    # variants measured before (this table's format only), so that --only adds to them
    results = stored["variants"] if stored.get("format") == TABLE_FORMAT else {}
    for row in results.values():  # rows stored before each kept its own commit were measured at the table's
        row.setdefault("commit", stored["commit"])
    running = head_commit()  # the code this run executes (HEAD may move while it trains)
    for name in names:
        describe, change = variants[name]
        cfg = change(copy.deepcopy(base))
        if args.init:
            cfg["init"] = args.init
        if not (REPO / cfg["init"]).is_file():
            parser.error(f"{name}: its init {cfg['init']} is missing")
        # scored below on more sets than a recipe's learning curve, so the loop's own validation is left out
        cfg.update(steps=args.steps, out_dir=str(Path(args.work) / args.suite / name), checkpoint_every=args.steps,
                   validation=[])
        start = time.monotonic()
        if args.rescore:
            checkpoint = Path(cfg["out_dir"]) / "last.pt"
            if not checkpoint.is_file():
                parser.error(f"--rescore: {checkpoint} is missing; train the variant first")
            minutes = results.get(name, {}).get("train_minutes", float("nan"))
        else:
            print(f"== {name}: {describe} ({args.steps} steps)", flush=True)
            checkpoint = train(TrainConfig.from_dict(cfg), progress=True).checkpoint
            minutes = (time.monotonic() - start) / 60
        rows = {s.name: summarise(score(checkpoint, s, args.height, args.threads, datasets[s.name])) for s in sets}
        if args.suite in SPREAD_SUITES:
            for s in sets:
                if s.name in held_out:
                    rows[s.name]["by_height"] = {h: rows[s.name]["fused"] if h == args.height else
                                                 score(checkpoint, s, h, args.threads, datasets[s.name])["fused"]["abs_rel"]
                                                 for h in HEIGHTS}
        results[name] = {"describe": describe, "steps": args.steps, "train_minutes": minutes, "init": cfg["init"],
                         "commit": running, **rows}
        write(results, base, base_path, args)  # after every variant, so an interrupted run keeps what it measured
    return 0


def spread_cell(row: dict, sets: tuple[str, ...]) -> str:
    """Per set, the largest fused A.Rel over the heights a row was scored at divided by the smallest."""
    def one(by_height: dict[str, float]) -> str:
        values = list(by_height.values())
        return f"{max(values) / min(values):.2f}× ({min(values):.3f}-{max(values):.3f})"
    return "; ".join(one(row[s]["by_height"]) if "by_height" in row.get(s, {}) else "-" for s in sets)


def measured_at(results: dict, commit: str) -> str:
    """Where the table's rows were measured: one commit, or each commit with its rows (``--only`` adds rows later)."""
    by_commit: dict[str, list[str]] = {}
    for name, row in results.items():
        by_commit.setdefault(row.get("commit", commit), []).append(name)
    if len(by_commit) <= 1:
        return f"at commit {next(iter(by_commit), commit)}"
    return "at commits " + ", ".join(f"{c} ({', '.join(names)})" for c, names in by_commit.items())


def write(results: dict, base: dict, base_path: Path, args: argparse.Namespace, commit: str | None = None) -> None:
    commit = commit or head_commit()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps({"format": TABLE_FORMAT, "commit": commit, "base_config": str(base_path.relative_to(REPO)),
                                                    "height": args.height, "variants": results}, indent=1, default=float))
    first = next(iter(results.values()), None)
    f = (lambda x: f"{x:.3f}")
    held_out, training = SUITE_SETS.get(args.suite, (HELD_OUT, TRAINING))
    fit_sets = "; ".join(s.removeprefix("train:") for s in training)
    video = first is not None and all(k in first.get(held_out[0], {}) for k in VIDEO_COLUMNS)
    spread = first is not None and all("by_height" in first.get(s, {}) for s in held_out)
    lines = [f"# {args.suite.replace('_', ' ').capitalize()}", "",
             f"`python bench/ablations.py --suite {args.suite} --steps {args.steps}` {measured_at(results, commit)}: each variant "
             f"fine-tunes `{(first or {}).get('init', base.get('init'))}` for {args.steps} steps with the recipe of `{base_path.relative_to(REPO)}` and "
             f"one choice changed (same seed), scored at {args.height} rows. Fused A.Rel, pixels pooled per region "
             "(obstacles: ≥ 0.3 m above the h/θ plane, < 40 m; near: < 20 m). Held-out: frames no variant trained on; "
             "fit: the variants' own training frames. Δ: the variant's mean held-out fused A.Rel minus the first "
             "row's (negative: the variant is better)."
             + (f" Video ({held_out[0]}): the photometric error of the neighbours warped by the depth and the "
                "ego-motion (0.85 (1 - SSIM) / 2 + 0.15 L1, per-pixel minimum; the same metric whatever a variant "
                "trains with), over the whole image / above the LiDAR's top row, and TAE." if video else ""), "",
             f"| variant | what changes | fit: fused / obstacles ({fit_sets}) | "
             + " | ".join(f"{s}: fused / obstacles / near" for s in held_out)
             + (f" | {held_out[0]}: photometric all / above LiDAR / TAE" if video else "")
             + " | Δ | ground fused / analytic (kitti_depth_gt; ddad_scene_01) | DDAD real sky published |"
             + (f" spread over {' / '.join(HEIGHTS)} rows ({'; '.join(held_out)}) |" if spread else ""),
             "|---|---|---|" + "---|" * (len(held_out) + video + spread) + "---|---|---|"]
    for name, r in results.items():
        fit = "; ".join(f"{f(r[s]['fused'])} / {f(r[s]['obstacles_fused'])}" for s in training if s in r)
        cells = [f"{f(r[s]['fused'])} / {f(r[s]['obstacles_fused'])} / {f(r[s]['near_obstacles_fused'])}" if s in r else "-"
                 for s in held_out]
        if video:
            v = r.get(held_out[0], {})
            cells.append(" / ".join(f"{v[k]:.4f}" if k in v else "-" for k in VIDEO_COLUMNS))
        delta = ""
        if first is not None and r is not first:
            diffs = [r[s]["fused"] - first[s]["fused"] for s in held_out if s in r and s in first]
            delta = f"{sum(diffs) / len(diffs):+.3f}"
        ground = "; ".join(f"{f(r[s]['ground_fused'])} / {f(r[s]['ground_analytic'])}" if s in r else "-"
                           for s in ("kitti_depth_gt", "ddad_scene_01"))
        sky = f"{r['ddad_scene_01']['sky']:.0%}" if "ddad_scene_01" in r else "-"
        spreads = f" {spread_cell(r, held_out)} |" if spread else ""
        lines.append(f"| {name} | {r['describe']} | {fit} | " + " | ".join(cells) + f" | {delta} | {ground} | {sky} |"
                     + spreads)
    if first is not None:
        prior = [f"{s} {f(first[s]['obstacles_prior'])} / {f(first[s]['near_obstacles_prior'])}" for s in held_out if s in first]
        lines += ["", "The layout prior on the same pixels (obstacles / near obstacles): " + "; ".join(prior) + "."]
    notes = out.with_name(f"{out.name}_notes.txt")  # what the numbers mean, by hand, one note a line
    if notes.is_file():
        lines += ["", "## Notes", ""] + [f"- {n}" for n in notes.read_text().strip().splitlines()]
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(main())
