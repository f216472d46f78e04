# The paper's recipe: VGG-s-bn regressing the key points from the two cameras' masks.
# AdamW, learning rate 1e-4 halved every 200 epochs, L1 loss, batch 64, dropout 0.5, at most
# 450 epochs with early stopping on the validation loss. Split by contiguous blocks of time:
# 90 % train (of which the last 10 % is validation) / 10 % test.
net: vgg_s_bn
target: keypoints          # or pcc: wrap-free (kappa cos phi, kappa sin phi) per section
optimizer: adamw
lr: 1.0e-4
lr_halve_every_epochs: 200
weight_decay: 1.0e-2
loss: l1
batch_size: 64
dropout: 0.5
max_epochs: 450
early_stopping_patience: 50
train_fraction: 0.9
val_fraction: 0.1
split_blocks: 1
seed: 0
time_budget_min: null      # minutes; null = no limit
preprocess:                # the paper's mask pipeline (voke preprocess preview shows it)
  output_size: 256
  median_ksize: 7
  threshold_method: mean
  threshold_block_size: 11
  threshold_c: 2.0
  morph_ksize: 7
  erode_iterations: 3
  dilate_iterations: 3
  invert: true             # the mask is True on the robot
