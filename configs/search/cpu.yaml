# The recipe search behind configs/train/vgg-s-bn-cpu.yaml (voke bench-accuracy --search):
# each variant is the base recipe with these fields changed, all trained for the same number of
# epochs on the demo-sized dataset (1200 frame pairs). The README's recipe table is its result.
# Ordered by what each answers first: the old recipe, the candidate, then one change at a time;
# the cand-* rows change one thing of the chosen recipe (cosine-mm-ema-aug).
base: configs/train/vgg-s-bn-cpu-old.yaml
variants:
  - {name: old-fp32, precision: fp32}
  - {name: cosine-mm-ema, dropout: 0.0, lr_schedule: cosine, warmup_epochs: 1, loss: keypoint_mm, ema_epochs: 1}
  - {name: old-bf16}
  - {name: cosine-ema, dropout: 0.0, lr_schedule: cosine, warmup_epochs: 1, ema_epochs: 1}
  - {name: cosine-mm, dropout: 0.0, lr_schedule: cosine, warmup_epochs: 1, loss: keypoint_mm}
  - {name: cosine-mm-ema-aug, dropout: 0.0, lr_schedule: cosine, warmup_epochs: 1, loss: keypoint_mm, ema_epochs: 1, augment_shift_px: 2, augment_erase: 0.1}
  - {name: cand-lr2e-3, dropout: 0.0, lr_schedule: cosine, warmup_epochs: 1, loss: keypoint_mm, ema_epochs: 1, augment_shift_px: 2, augment_erase: 0.1, lr: 2.0e-3}
  - {name: cand-wd0.05, dropout: 0.0, lr_schedule: cosine, warmup_epochs: 1, loss: keypoint_mm, ema_epochs: 1, augment_shift_px: 2, augment_erase: 0.1, weight_decay: 0.05}
  - {name: cand-aug-strong, dropout: 0.0, lr_schedule: cosine, warmup_epochs: 1, loss: keypoint_mm, ema_epochs: 1, augment_shift_px: 4, augment_rotate_deg: 1.0, augment_scale: 0.02, augment_erase: 0.2}
