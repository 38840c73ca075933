# Candidate recipe (2026-12-15): the whole-frame recipe (configs/train_fullframe.yaml) with the auxiliary
# log-range head (configs/train_range_head.yaml) and the whole 48-epoch schedule (three learning-rate
# stages): the earlier whole-frame runs stopped at 29-32 epochs, in the second stage. Measured (docs/experiments.md):
# 48 epochs in 56.8 min, held-out terrains 0.836 / 0.623 (0.839 / 0.629 mirror-averaged), Jerlov I 0.820 / 0.603,
# but sim1 / sim2 transects 0.443 / 0.492 m: not the shipped recipe.
model:
  position_input: true
  input_stride: 4
  widths: [12, 24, 48, 96]
  range_head: true
range_loss_weight: 0.5
crop_width_px: 512
crop_height_px: 384
loss_stride_px: 2
epochs: 48
lr_step_epochs: 16
lr_gamma: 0.3
max_minutes: 66.0
