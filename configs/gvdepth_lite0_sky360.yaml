# The sky and KITTI-360 run: the screened-tall run's final model (runs/gvdepth_lite0_screened_tall_long/final_mean.pt, `make
# screened-tall-final`: on the city's held-out frames 0.151 / 0.223 / 0.239 all / obstacles / near, the best so far)
# continued with a second real car and camera (KITTI-360 drive 0000, its first 14 frames; the last 6 validate), the
# sky term twice as strong (the candidate publishes DDAD's sky as near depth), and the city's frames re-rendered from
# mountings 0.3 m lower to 0.6 m higher (1.35-2.25 m: the 2.1 m camera that breaks both models) from their surface
# depth. lr 1e-5 -> 1e-6, as the third run: the tail's mean is the model.
#   make sky360-run MINUTES=120    # resumes runs/gvdepth_lite0_sky360/state.pt where it exists
init: runs/gvdepth_lite0_screened_tall_long/final_mean.pt
model: {ground_head: true}
data:
  - {format: kitti-raw, drive: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0005_sync, frames: [0, 89], video: [-1, 1], stereo: {views: true, surfaces: true}, drop_hidden_returns: {rows_above_px: 8}, weight: 2.5}
  - {format: kitti-raw, drive: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_sfnd_sync, frames: [0, 54], drop_hidden_returns: {rows_above_px: 8}, weight: 2.0}
  - {format: kitti-object, root: ../shared/data/kitti_object, drop_hidden_returns: {rows_above_px: 8}, weight: 2.0}
  - {format: kitti-360, root: ../shared/data/kitti360, frames: [0, 13], drop_hidden_returns: {rows_above_px: 8}, weight: 1.5}
  - {format: synthetic, preset: kitti, count: 150, width: 640, seed: 11, weight: 0.8}
  - {format: synthetic, preset: waymo, count: 100, width: 480, seed: 12, weight: 0.45}
validation:
  - {name: city_90-109, format: kitti-raw, drive: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0005_sync, frames: [90, 109]}
  - {name: sfnd_60-76, format: kitti-raw, drive: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_sfnd_sync, frames: [60, 76]}
  - {name: kitti360_14-19, format: kitti-360, root: ../shared/data/kitti360, frames: [14, 19]}
  - {name: kitti_depth_gt, format: kitti-depth, root: ../shared/data/kitti_depth_gt}
  - {name: ddad_scene_01, format: ddad, root: ../shared/data/ddad_format/test_scene/scene_01}
validate_every: 500
height_range: [160, 224]
inference_height: 192
crop_range: [0.85, 1.0]
pixels_per_batch: 500000
flip: true
photometric: null
encoder_lr_scale: 1.0
height_change_m: [-0.3, 0.6]
height_change_probability: 0.3
sky_depth_m: 100.0
real_sky: true
sky_replacement: 0.5
copy_paste: {probability: 0.3}
batch_size: 4
accumulate: 1
steps: 1500
lr: 1.0e-5
lr_end: 1.0e-6
loss_weights: {silog: 1.0, unc: 0.5, con: 0.1, sky: 2.0, obstacle: 1.0, ground: 2.0, photo: 1.0, smooth: 0.001, ground_head: 1.0}
photo_region: above_lidar
obstacle_height_m: 0.3
checkpoint_every: 50
state_precision: compact
threads: 1
seed: 7
out_dir: out/train_sky360
