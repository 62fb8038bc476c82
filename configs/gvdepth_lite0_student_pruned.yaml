# Issue-24 probe: a student for speed. v2 (the bundled model) pruned back to v1's decoder and cue-UNet widths
# (decoder 64/48/32/16, UNets 16/16/16/32: 0.68x v2's time in fp32, docs/results/history/frontier.md) by keeping the leading
# channels of each widened layer (gvdepth_core/model/widen.py: narrowed, the inverse of the widening v2 started
# from), then fine-tuned on v2's own recipe (its frames, losses and band) at v2's end learning rate scale.
# The question: how close to v2 does a pruned student get in a few hundred steps (within 2% of its accuracy)?
#   gvdepth train --config configs/gvdepth_lite0_student_pruned.yaml
init: gvdepth_core/models/gvdepth_lite0_kitti.pt
data:
  - {format: kitti-raw, drive: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_sfnd_sync, frames: [0, 54], weight: 2.5}
  - {format: kitti-object, root: ../shared/data/kitti_object, weight: 2.5}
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
batch_size: 4
accumulate: 1
steps: 300
lr: 1.0e-4
lr_end: 1.0e-5
loss_weights: {silog: 1.0, unc: 0.5, con: 0.1, sky: 1.0, obstacle: 1.0, ground: 2.0}
obstacle_height_m: 0.3
checkpoint_every: 100
threads: 1
seed: 4
model: {decoder_channels: [64, 48, 32, 16], unet_channels: [16, 16, 16, 32]}
out_dir: out/probe_student_pruned
