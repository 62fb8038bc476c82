# Candidate bundled model: the bundled model fine-tuned further with a recipe that fits its frames.
# Against configs/gvdepth_lite0_kitti_real.yaml: a narrower band (160-224 rows) and milder crops (0.75-1.0), so a
# frame's objects keep their size; mild photometric changes; real frames sampled 4:1 over synthetic ones; an
# obstacle loss term on GT pixels >= 0.3 m above the ground plane; the real frames' no-return sky labelled for the
# sky loss, and a labelled sky painted over the unobserved top of half the real samples; copy-paste of the
# kitti_object cars and people onto other frames' ground (p 0.3). What each choice bought at 250 steps:
# docs/results/history/recipe_candidates.md. Same training frames as v1: the shared drive's frames 0-54 and the 12
# kitti_object frames, plus two synthetic setups.
# Reproduce: gvdepth train --config configs/gvdepth_lite0_kitti_obstacles.yaml  (2-core CPU; see its model card)
init: out/baseline/gvdepth_lite0_kitti_v1.pt  # the v1 bundled model; `make baseline-model` restores it from git history
data:
  - {format: kitti-raw, drive: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_sfnd_sync, frames: [0, 54], weight: 2.5}
  - {format: kitti-object, root: ../shared/data/kitti_object, weight: 2.5}
  - {format: synthetic, preset: kitti, count: 150, width: 640, seed: 11, weight: 0.8}
  - {format: synthetic, preset: waymo, count: 100, width: 480, seed: 12, weight: 0.45}
height_range: [160, 224]
inference_height: 192
crop_range: [0.75, 1.0]
pixels_per_batch: 500000
flip: true
photometric: {probability: 0.5, brightness: 0.15, contrast: 0.15, saturation: 0.15, gamma: 0.1, blur_probability: 0.1, jpeg_probability: 0.1}
encoder_lr_scale: 1.0
sky_depth_m: 100.0
real_sky: true
sky_replacement: 0.5
copy_paste: {probability: 0.3, max_objects: 3}
batch_size: 4
accumulate: 1
steps: 1500
lr: 2.0e-4
lr_end: 1.0e-5
loss_weights: {silog: 1.0, unc: 0.5, con: 0.1, sky: 0.5, obstacle: 1.0}
obstacle_height_m: 0.3
checkpoint_every: 50
threads: 2
seed: 1
out_dir: out/train_obstacles
