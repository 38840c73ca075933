# Candidate recipe (2026-12-16): configs/train_sunless_clear.yaml trained on pooled frames
# (`pooled_augmentation`: the frames pooled by the input stride once, augmented at 128x96), which makes a
# whole-frame step 1.4x faster (0.37 -> 0.26 s, batch 12, this VM); 39 epochs planned (27 in the full-frame recipe):
#   reefmap simulate dataset --out data/sunless1k --images 1000 --seed 3 --sunless-fraction 1.0 --terrain-extent -1 9 -4 4
#   reefmap simulate dataset --out data/clear1k --images 1000 --seed 4 --water IA --terrain-extent -1 9 -4 4
#   reefmap train --data data/train3k --data data/sunless1k --data data/clear1k --out data/model_pooled \
#       --config configs/train_pooled.yaml
# Measured (docs/experiments.md): 29 epochs in the budget (denormals, since flushed),
# held-out 0.841 / 0.632, Jerlov I 0.839 / 0.635; not shipped.
model:
  position_input: true
  input_stride: 4
  widths: [12, 24, 48, 96]
  range_head: true
range_loss_weight: 0.5
crop_width_px: 512
crop_height_px: 384
loss_stride_px: 4
pooled_augmentation: true
epochs: 39
lr_step_epochs: 13
lr_gamma: 0.3
max_minutes: 75.0
