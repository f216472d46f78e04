# The accuracy benchmark's recipe before the recipe search (kept as the search's base, so the
# search can be repeated): lr 1e-3 halved every 4 epochs, batch 32, dropout 0.5, L1 loss.
net: vgg_s_bn
target: keypoints
optimizer: adamw
lr: 1.0e-3
lr_halve_every_epochs: 4
weight_decay: 1.0e-2
loss: l1
batch_size: 32
dropout: 0.5
max_epochs: 200
early_stopping_patience: 12
train_fraction: 0.9
val_fraction: 0.1
split_blocks: 1
seed: 0
time_budget_min: 60
preprocess:
  output_size: 256
  median_ksize: 7
  threshold_method: mean
  threshold_block_size: 11
  threshold_c: 2.0
  morph_ksize: 7
  erode_iterations: 3
  dilate_iterations: 3
  invert: true
