# The stereo run, the long run with the new signals: the long run's recipe (configs/gvdepth_lite0_long_video.yaml)
# continued from its committed final state (step 6000), with
# - drive 0005's right camera as a view-synthesis source at the 0.53 m baseline (stereo views: level with the
#   baseline in a 150-step probe, docs/results/history/stereo_probes.md; a signal that needs hours, not a probe), and
# - a ground head trained with the network (docs/results/history/ground_head.md: fit alone on the frozen long-run model,
#   it gives the ground back on every held-out set): where it is sure, the fused depth is the analytic h/θ ground.
# SGM labels and rotation homographies stay out: each cost more held-out sets than it helped in its probe.
# Its first session (steps 0-~1350, 2026-12-21) ran the ground head at stride 2; it runs at stride 4 since (the same
# weights: a 3x3 conv does not care about the resolution; 14% of the model's time at stride 2, ~5% at stride 4), and
# its validation points of that session snap without the agreement check (GROUND_HEAD_AGREEMENT came after it
# started): kitti_depth_gt's obstacles read 0.25-0.28 there, ~0.19 with the check (docs/results/history/ground_head.md).
# 6000 steps at 1 thread is about 6 h of this CPU, across sessions:
#   gvdepth train --config configs/gvdepth_lite0_stereo_long.yaml --for-minutes 100 --out-dir out/train_stereo_long
#   gvdepth train --resume runs/gvdepth_lite0_stereo_long/state.pt --for-minutes 100 --out-dir out/train_stereo_long
# (make stereo-long-run does either and commits nothing; the state is copied to runs/gvdepth_lite0_stereo_long/).
init: runs/gvdepth_lite0_long_video/state.pt
model: {ground_head: true}
data:
  - {format: kitti-raw, drive: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0005_sync, frames: [0, 89], video: [-1, 1], stereo: {views: true}, weight: 2.5}
  - {format: kitti-raw, drive: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_sfnd_sync, frames: [0, 54], weight: 2.0}
  - {format: kitti-object, root: ../shared/data/kitti_object, weight: 2.0}
  - {format: synthetic, preset: kitti, count: 150, width: 640, seed: 11, weight: 0.8}
  - {format: synthetic, preset: waymo, count: 100, width: 480, seed: 12, weight: 0.45}
validation:
  - {name: city_90-109, format: kitti-raw, drive: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0005_sync, frames: [90, 109]}
  - {name: sfnd_60-76, format: kitti-raw, drive: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_sfnd_sync, frames: [60, 76]}
  - {name: kitti_depth_gt, format: kitti-depth, root: ../shared/data/kitti_depth_gt}
  - {name: ddad_scene_01, format: ddad, root: ../shared/data/ddad_format/test_scene/scene_01}
validate_every: 300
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
lr: 5.0e-5
lr_end: 1.0e-6
loss_weights: {silog: 1.0, unc: 0.5, con: 0.1, sky: 1.0, obstacle: 1.0, ground: 2.0, photo: 1.0, smooth: 0.001, ground_head: 1.0}
photo_region: above_lidar
obstacle_height_m: 0.3
checkpoint_every: 100
state_precision: compact
threads: 1
seed: 7
out_dir: out/train_stereo_long
