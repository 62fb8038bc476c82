# The bundled demo model: fusion, Lite0 (ImageNet init), trained on two synthetic camera setups (KITTI-like
# and Waymo-like); DDAD-, Argoverse- and DrivingStereo-like setups stay unseen for the zero-shot numbers.
# Sized for a 2-core CPU: low resolution, a short schedule.
model: {backbone: tf_efficientnet_lite0, encoder_weights: imagenet, representation: fusion}
data:
  - {format: synthetic, preset: kitti, count: 300, width: 320, seed: 1}
  - {format: synthetic, preset: waymo, count: 300, width: 320, seed: 2}
height_range: [64, 96]
crop_range: [0.6, 1.0]
batch_size: 4
accumulate: 2
steps: 2000
lr: 3.0e-4
lr_end: 1.0e-5
loss_weights: {silog: 1.0, unc: 0.5, con: 0.1}
checkpoint_every: 100
threads: 2
seed: 0
out_dir: out/train_demo
