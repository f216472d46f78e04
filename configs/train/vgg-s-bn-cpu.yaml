# The CPU recipe (voke bench-accuracy, make demo): the paper's VGG-s-bn, masks, split and AdamW,
# trained the way a short CPU budget needs. Chosen by the recipe search in
# configs/search/cpu.yaml (README, "Choosing the CPU recipe"); the recipe before it is
# configs/train/vgg-s-bn-cpu-old.yaml.
# - lr 1e-3 with a one-epoch warm-up, then a cosine decay that reaches zero at the last step, so
#   the run anneals within the epochs it has (not fixed halvings);
# - no dropout: at these budgets VGG-s-bn underfits, it does not overfit;
# - the loss is the mean key point error in mm, what evaluation scores;
# - an exponential moving average of the weights (time constant one epoch) is validated, kept
#   as best.pt and used live;
# - bf16 autocast on CPUs with bf16 hardware, fp32 elsewhere (precision: auto);
# - mask-space augmentation: each camera's mask shifted by up to 2 px, a rectangle erased from
#   one in ten (less overfitting, and some tolerance of a camera that moved a little).
# - weight decay 0.05: the benchmark's network fitted its training frames four times better than
#   its test block (0.45 against 1.77 mm with 0.01); at the demo's size 0.05 gave 3.02 against
#   3.18 mm (README, "Choosing the CPU recipe").
# A fixed amount of work, so the result does not depend on the machine's load: 80 epochs of the
# benchmark's 4860 training frames, chosen to fit 60 minutes on the quiet 2-core reference
# machine (README, "Accuracy benchmark"). The demo trains 30 epochs of its 1200 frames
# (voke_align/app/demo.py).
net: vgg_s_bn
target: keypoints
optimizer: adamw
lr: 1.0e-3
lr_schedule: cosine
warmup_epochs: 1
weight_decay: 5.0e-2
loss: keypoint_mm
batch_size: 32
dropout: 0.0
ema_epochs: 1
precision: auto
augment_shift_px: 2
augment_erase: 0.1
max_epochs: 80
early_stopping_patience: 0
split: blocks
train_fraction: 0.9
val_fraction: 0.1
split_blocks: 1
seed: 0
time_budget_min: null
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
