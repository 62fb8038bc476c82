# The bundled model: the synthetic demo model fine-tuned on real KITTI LiDAR frames (the shared 77-frame drive's
# frames 0-54, the 12 kitti_object frames) mixed with two synthetic setups (which know their sky), over a
# 96-384 row band with crops down to 0.4 of the image. Validation: the drive's frames 60-76 (later in time, a
# 0.5 s gap), kitti_depth_gt (other drives), DDAD scene_01 (another camera) and the synthetic presets.
# Reproduce: gvdepth train --config configs/gvdepth_lite0_kitti_real.yaml  (~35 min on the 2-core CPU)
# max_depth_m 150: the far bound of C_Y lies beyond the published 80 m, so the vertical cue can put the sky out of range
model: {vertical_row: relative, max_depth_m: 150.0}
# the synthetic-only demo model (docs/models/gvdepth_lite0_synthetic.md); `make init-model` restores it from git history
init: out/init/gvdepth_lite0_synthetic.pt
data:
  - {format: kitti-raw, drive: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_sfnd_sync, frames: [0, 54], weight: 3.0}
  - {format: kitti-object, root: ../shared/data/kitti_object, weight: 1.5}
  - {format: synthetic, preset: kitti, count: 150, width: 640, seed: 11, weight: 1.0}
  - {format: synthetic, preset: waymo, count: 100, width: 480, seed: 12, weight: 0.5}
height_range: [96, 384]
inference_height: 192
crop_range: [0.4, 1.0]
pixels_per_batch: 500000
flip: true
photometric: {}
encoder_lr_scale: 0.5
sky_depth_m: 100.0
batch_size: 4
accumulate: 1
steps: 1600
lr: 2.0e-4
lr_end: 1.0e-5
loss_weights: {silog: 1.0, unc: 0.5, con: 0.1, sky: 0.5}
checkpoint_every: 100
threads: 2
seed: 0
out_dir: out/train_kitti_real
