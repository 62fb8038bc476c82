# The default fusion model: Lite0 (ImageNet init) trained on one synthetic camera setup (KITTI-like).
model: {backbone: tf_efficientnet_lite0, encoder_weights: imagenet, representation: fusion}
data:
  - {format: synthetic, preset: kitti, count: 2000, width: 416}
height_range: [96, 160]
crop_range: [0.6, 1.0]
batch_size: 8
accumulate: 2
steps: 20000
lr: 1.0e-4
lr_end: 1.0e-5
loss_weights: {silog: 1.0, unc: 0.5, con: 0.1}
checkpoint_every: 1000
threads: 2
out_dir: out/train_fusion_kitti
