# The accuracy benchmark's recipe (voke bench-accuracy): the paper's VGG-s-bn, L1 loss, AdamW,
# dropout 0.5, masks and split as in the paper, but made for an hour on a 2-core CPU, which
# gets through only about 15-30 epochs of 5400 frames instead of the paper's 450 on a GPU:
# - learning rate 1e-3 (not 1e-4), halved every 4 epochs (not 200), so the run anneals within
#   the epochs it can afford;
# - batch 32 (not 64): twice the optimisation steps per epoch at the same cost per frame.
# The benchmark sets time_budget_min (60 by default); max_epochs is only an upper bound.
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
