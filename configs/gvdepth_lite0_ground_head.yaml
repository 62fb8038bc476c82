# The ground where h and θ put it: a ground head added to the long run's model and fit on its frozen
# features (train_only), on the long run's own data mix: ground = LiDAR (or synthetic) depth within 0.1 m of the
# h/θ plane, not ground = 0.3 m or more above it, and the sky. Where the head is sure (p >= 0.9) the fused depth is
# the analytic ground depth; everything else is the long run's model unchanged. The σ heads cannot be taught this
# on frames the network fits (docs/results/history/finish_probes.md); a classifier of road pixels is a different question,
# one that carries to frames never seen.
#   gvdepth train --config configs/gvdepth_lite0_ground_head.yaml
init: runs/gvdepth_lite0_long_video/state.pt
model: {ground_head: true}
train_only: [ground_head]
data:
  - {format: kitti-raw, drive: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0005_sync, frames: [0, 89], weight: 2.5}
  - {format: kitti-raw, drive: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_sfnd_sync, frames: [0, 54], weight: 2.0}
  - {format: kitti-object, root: ../shared/data/kitti_object, weight: 2.0}
  - {format: synthetic, preset: kitti, count: 150, width: 640, seed: 11, weight: 0.8}
  - {format: synthetic, preset: waymo, count: 100, width: 480, seed: 12, weight: 0.45}
height_range: [160, 224]
inference_height: 192
crop_range: [0.85, 1.0]
pixels_per_batch: 500000
flip: true
sky_depth_m: 100.0
real_sky: true
sky_replacement: 0.5
copy_paste: {probability: 0.3}
batch_size: 4
accumulate: 1
steps: 400
lr: 1.0e-3
lr_end: 1.0e-4
loss_weights: {ground_head: 1.0}
obstacle_height_m: 0.3
checkpoint_every: 100
state_precision: full
threads: 1
seed: 5
out_dir: out/train_ground_head
