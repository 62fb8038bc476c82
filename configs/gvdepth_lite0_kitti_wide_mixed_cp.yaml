# The bundled model's recipe (configs/gvdepth_lite0_kitti_wide_mixed.yaml) with geometry-aware copy-paste (p 0.3, up
# to 3 objects: labelled kitti_object cars and people pasted at other depths on the ground, scale, contact row and
# depth consistent with h/θ). At 250 steps (docs/results/history/recipe_fit.md, wide_copy_paste against wide) it bought DDAD
# 0.583 -> 0.452 (near obstacles 1.091 -> 0.800) for a little on the KITTI sets.
# At full length, trained twice (docs/results/real_accuracy_notes.txt): both runs better than v2 on both KITTI sets
# and worse on DDAD; v2 stays the default.
# Reproduce: make baseline-model && gvdepth train --config configs/gvdepth_lite0_kitti_wide_mixed_cp.yaml (~40 min)
init: out/baseline/gvdepth_lite0_kitti_v1.pt
data:
  - {format: kitti-raw, drive: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_sfnd_sync, frames: [0, 54], weight: 2.5}
  - {format: kitti-object, root: ../shared/data/kitti_object, weight: 2.5}
  - {format: synthetic, preset: kitti, count: 150, width: 640, seed: 11, weight: 0.8}
  - {format: synthetic, preset: waymo, count: 100, width: 480, seed: 12, weight: 0.45}
height_range: [160, 224]
inference_height: 192
crop_range: [0.85, 1.0]
pixels_per_batch: 500000
flip: true
photometric: null
encoder_lr_scale: 1.0
sky_depth_m: 100.0
real_sky: true
sky_replacement: 0.5
copy_paste: {probability: 0.3, max_objects: 3}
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
model: {decoder_channels: [128, 96, 48, 16], unet_channels: [16, 32, 64, 128]}
out_dir: out/train_wide_mixed_cp
