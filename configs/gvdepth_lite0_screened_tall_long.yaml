# The screened-tall run: the second run's final model (runs/gvdepth_lite0_screened_long/final_mean.pt, `make
# screened-long-final`) continued for 1500 steps with the screen of the labels looking farther up (8 rows above a
# return for a nearer one, 4 columns either side: `drop_hidden_returns: {rows_above_px: 8}`). A sparse scan puts the
# road seen over a roof more than 4 rows below the car's nearest return; on the city's held-out frames SGM stereo
# disagrees with 64% of the returns the 8 rows add. In 300-step probes from the first run's final model
# (docs/results/history/final_model_probes.md, screened_tall, seeds 7 and 8) it was better than the 4-row screen on the
# obstacles and near obstacles of every held-out set at both seeds (DDAD near 0.639 / 0.663 -> 0.621 / 0.601), at a
# small cost on the ground (kitti_depth_gt 0.051 / 0.052 -> 0.053 / 0.053); the 8 px window (screened_wide) gained
# more on the city and cost the ground more. lr 1e-5 -> 1e-6: the tail's mean is the model.
#   gvdepth train --config configs/gvdepth_lite0_screened_tall_long.yaml --for-minutes 100 --keep-every 100
#   gvdepth train --resume out/train_screened_tall_long/last.pt --for-minutes 100 --keep-every 100
init: runs/gvdepth_lite0_screened_long/final_mean.pt
model: {ground_head: true}
data:
  - {format: kitti-raw, drive: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0005_sync, frames: [0, 89], video: [-1, 1], stereo: {views: true}, drop_hidden_returns: {rows_above_px: 8}, weight: 2.5}
  - {format: kitti-raw, drive: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_sfnd_sync, frames: [0, 54], drop_hidden_returns: {rows_above_px: 8}, weight: 2.0}
  - {format: kitti-object, root: ../shared/data/kitti_object, drop_hidden_returns: {rows_above_px: 8}, weight: 2.0}
  - {format: synthetic, preset: kitti, count: 150, width: 640, seed: 11, weight: 0.8}
  - {format: synthetic, preset: waymo, count: 100, width: 480, seed: 12, weight: 0.45}
validation:
  - {name: city_90-109, format: kitti-raw, drive: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0005_sync, frames: [90, 109]}
  - {name: sfnd_60-76, format: kitti-raw, drive: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_sfnd_sync, frames: [60, 76]}
  - {name: kitti_depth_gt, format: kitti-depth, root: ../shared/data/kitti_depth_gt}
  - {name: ddad_scene_01, format: ddad, root: ../shared/data/ddad_format/test_scene/scene_01}
validate_every: 750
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
steps: 1500
lr: 1.0e-5
lr_end: 1.0e-6
loss_weights: {silog: 1.0, unc: 0.5, con: 0.1, sky: 1.0, obstacle: 1.0, ground: 2.0, photo: 1.0, smooth: 0.001, ground_head: 1.0}
photo_region: above_lidar
obstacle_height_m: 0.3
checkpoint_every: 100
state_precision: compact
threads: 2
seed: 7
out_dir: out/train_screened_tall_long
