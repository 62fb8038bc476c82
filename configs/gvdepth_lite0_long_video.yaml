# The long, resumable video run. v2's recipe (configs/gvdepth_lite0_kitti_wide_mixed.yaml) fine-tuned from the
# bundled v2 with the city drive 0005 added: its LiDAR on frames 0-89 and view synthesis from its neighbours
# (t-1, t+1, OXTS ego-motion: photometric SSIM + L1, per-pixel minimum, auto-masking, edge-aware smoothness), the
# signal that reaches above the LiDAR's top row, applied there only (photo_region: above_lidar: where the LiDAR
# looks, it teaches; at 300 steps the photometric term on every pixel was behind the run without it on the LiDAR's
# pixels, by no more than each run moved between checkpoints: docs/results/history/video_probe.md). Frames 90-109 of that
# drive are never trained on (validation).
# 6000 steps at 1 thread is about 6 h of this CPU, across sessions:
#   gvdepth train --config configs/gvdepth_lite0_long_video.yaml --for-minutes 100       # the first session
#   gvdepth train --resume runs/gvdepth_lite0_long_video/state.pt --for-minutes 100      # every later one
# The run ended at step 6000; its state (compact: fp16 weights, bf16 moments) is in git history, restored to
# runs/gvdepth_lite0_long_video/state.pt by `make long-run-state`.
init: gvdepth_core/models/gvdepth_lite0_kitti.pt
data:
  - {format: kitti-raw, drive: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0005_sync, frames: [0, 89], video: [-1, 1], weight: 2.5}
  - {format: kitti-raw, drive: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_sfnd_sync, frames: [0, 54], weight: 2.0}
  - {format: kitti-object, root: ../shared/data/kitti_object, weight: 2.0}
  - {format: synthetic, preset: kitti, count: 150, width: 640, seed: 11, weight: 0.8}
  - {format: synthetic, preset: waymo, count: 100, width: 480, seed: 12, weight: 0.45}
validation:
  - {name: city_90-109, format: kitti-raw, drive: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0005_sync, frames: [90, 109]}
  - {name: sfnd_60-76, format: kitti-raw, drive: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_sfnd_sync, frames: [60, 76]}
  - {name: kitti_depth_gt, format: kitti-depth, root: ../shared/data/kitti_depth_gt}
  - {name: ddad_scene_01, format: ddad, root: ../shared/data/ddad_format/test_scene/scene_01}
validate_every: 150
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
copy_paste: {probability: 0.3}
batch_size: 4
accumulate: 1
steps: 6000
lr: 1.0e-4
lr_end: 1.0e-6
loss_weights: {silog: 1.0, unc: 0.5, con: 0.1, sky: 1.0, obstacle: 1.0, ground: 2.0, photo: 1.0, smooth: 0.001}
photo_region: above_lidar
obstacle_height_m: 0.3
checkpoint_every: 100
state_precision: compact
threads: 1
seed: 3
model: {decoder_channels: [128, 96, 48, 16], unet_channels: [16, 32, 64, 128]}
out_dir: out/train_long_video
