# Issue-16 candidate 3 (the full-length run of this session): the fit recipe (configs/gvdepth_lite0_kitti_fit.yaml,
# docs/results/history/recipe_fit.md) with the ground term (weight 2: at 250 steps weight 1 bought 0.097 -> 0.090 on the
# drive's ground and 0.082 -> 0.076 on DDAD's, nothing lost) and the sky hinge at weight 1 (0.5 left 72% of DDAD's
# real sky published). Same real training frames as v1: the shared drive's frames 0-54 and the 12 kitti_object
# frames; no synthetic frames.
# Reproduce: make baseline-model && gvdepth train --config configs/gvdepth_lite0_kitti_fit_ground.yaml  (~30 min here)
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
loss_weights: {silog: 1.0, unc: 0.5, con: 0.1, sky: 1.0, obstacle: 1.0, ground: 2.0}
obstacle_height_m: 0.3
checkpoint_every: 50
threads: 2
seed: 1
out_dir: out/train_fit_ground
