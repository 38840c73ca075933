# The shipped model's training run (`make model`): the four training sets of the Makefile (8,000 frames
# of 300 + 100 + 100 terrains in their water types' own haze and in varied haze; the held-out terrains' seeds are
# split off each the same way), whole 512x384 frames into a quarter-resolution encoder with wider stages and an
# auxiliary log-range head, 32 epochs with the rate cut every 11, the weights' moving average validated and kept.
# fit_schedule_to_budget keeps training inside 60 minutes: a machine that runs an epoch in <= 1.8 min (this VM on a
# fast day: 1.3 min, 41 min in all) runs the whole plan; a slower one runs fewer epochs with the cuts at the same
# shares (on a slow day, 3.1 min an epoch, about 18 epochs: a weaker model, docs/ranging.md). The shipped weights
# come from the whole plan (run with the budget lifted on a slow day; docs/experiments.md).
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
epochs: 32
lr_step_epochs: 11
lr_gamma: 0.3
max_minutes: 60.0
fit_schedule_to_budget: true
ema_decay: 0.999
