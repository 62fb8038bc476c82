# Issue-16 candidate 4: the fit-and-ground recipe (configs/gvdepth_lite0_kitti_fit_ground.yaml) with what keeps
# other cameras and heights: the synthetic frames back (they label the sky, and show other setups), the band
# 160-224 rows with mild crops (0.85-1) and flips. The fit-and-ground model met the fit targets and the drive's,
# but at one height its accuracy fell 1.5-2.3x across heights, DDAD's ground went 0.052 -> 0.080 and its real sky
# came in at 15 m (docs/results/real_accuracy_notes.txt).
# Reproduce: make baseline-model && gvdepth train --config configs/gvdepth_lite0_kitti_fit_mixed.yaml  (~35 min here)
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
out_dir: out/train_fit_mixed
