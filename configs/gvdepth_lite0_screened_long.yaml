# The screened run: the stereo long run's recipe (configs/gvdepth_lite0_stereo_long.yaml) continued from its
# final model (runs/gvdepth_lite0_stereo_long/final_mean.pt, `make stereo-long-final`) for 2500 steps with the LiDAR
# returns the camera cannot see left out of every real entry's labels (drop_hidden_returns: the road seen over a car's
# roof, which a raw projection puts on the roof line). In 300-step probes from the final model it was the one change
# better than the plain continuation on the city at both seeds without costing sfnd, and DDAD better at both
# (docs/results/history/final_model_probes.md). A learning rate between the long run's and the probes' (2e-5 -> 1e-6): long
# enough to move the model, low enough that the tail's mean is a model.
#   gvdepth train --config configs/gvdepth_lite0_screened_long.yaml --for-minutes 100 --keep-every 100
#   gvdepth train --resume out/train_screened_long/last.pt --for-minutes 100 --keep-every 100
init: runs/gvdepth_lite0_stereo_long/final_mean.pt
model: {ground_head: true}
data:
  - {format: kitti-raw, drive: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0005_sync, frames: [0, 89], video: [-1, 1], stereo: {views: true}, drop_hidden_returns: true, weight: 2.5}
  - {format: kitti-raw, drive: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_sfnd_sync, frames: [0, 54], drop_hidden_returns: true, weight: 2.0}
  - {format: kitti-object, root: ../shared/data/kitti_object, drop_hidden_returns: true, weight: 2.0}
  - {format: synthetic, preset: kitti, count: 150, width: 640, seed: 11, weight: 0.8}
  - {format: synthetic, preset: waymo, count: 100, width: 480, seed: 12, weight: 0.45}
validation:
  - {name: city_90-109, format: kitti-raw, drive: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0005_sync, frames: [90, 109]}
  - {name: sfnd_60-76, format: kitti-raw, drive: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_sfnd_sync, frames: [60, 76]}
  - {name: kitti_depth_gt, format: kitti-depth, root: ../shared/data/kitti_depth_gt}
  - {name: ddad_scene_01, format: ddad, root: ../shared/data/ddad_format/test_scene/scene_01}
validate_every: 1250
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
steps: 2500
lr: 2.0e-5
lr_end: 1.0e-6
loss_weights: {silog: 1.0, unc: 0.5, con: 0.1, sky: 1.0, obstacle: 1.0, ground: 2.0, photo: 1.0, smooth: 0.001, ground_head: 1.0}
photo_region: above_lidar
obstacle_height_m: 0.3
checkpoint_every: 100
state_precision: compact
threads: 1
seed: 7
out_dir: out/train_screened_long
