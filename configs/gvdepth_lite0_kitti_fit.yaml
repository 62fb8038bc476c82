# Issue-16 candidate 2: the recipe that fitted best at 250 steps (docs/results/history/recipe_candidates.md, `fit_only`)
# with the real sky labelled and sky replacement, run to full length. Against
# configs/gvdepth_lite0_kitti_obstacles.yaml: one height (192 rows), no crops, flips, photometric changes,
# synthetic frames or copy-paste; the obstacle term, the no-return sky labels and a labelled sky painted over the
# unobserved top of half the real samples stay. Same real training frames as v1: the shared drive's frames 0-54 and
# the 12 kitti_object frames.
# Reproduce: make baseline-model && gvdepth train --config configs/gvdepth_lite0_kitti_fit.yaml
init: out/baseline/gvdepth_lite0_kitti_v1.pt
data:
  - {format: kitti-raw, drive: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_sfnd_sync, frames: [0, 54], weight: 2.5}
  - {format: kitti-object, root: ../shared/data/kitti_object, weight: 2.5}
height_range: [192, 192]
inference_height: 192
crop_range: [1.0, 1.0]
pixels_per_batch: 500000
flip: false
photometric: null
encoder_lr_scale: 1.0
sky_depth_m: 100.0
real_sky: true
sky_replacement: 0.5
batch_size: 4
accumulate: 1
steps: 1200
lr: 2.0e-4
lr_end: 1.0e-5
loss_weights: {silog: 1.0, unc: 0.5, con: 0.1, sky: 0.5, obstacle: 1.0}
obstacle_height_m: 0.3
checkpoint_every: 50
threads: 2
seed: 1
out_dir: out/train_fit
