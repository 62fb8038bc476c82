# A few steps of the full loop on a tiny network: checks an install, not a model.
model: {backbone: tiny, encoder_weights: null, representation: fusion}
data:
  - {format: synthetic, preset: kitti, count: 8, width: 160}
height_range: [48, 64]
crop_range: [0.6, 1.0]
batch_size: 2
accumulate: 2
steps: 4
checkpoint_every: 2
out_dir: out/train_smoke
