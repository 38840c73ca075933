# The shipped recipe (configs/train_shipped.yaml) with half the training frames grey-world balanced before the
# shipped tone (docs/experiments.md, "real water: half the frames white-balanced in the whole recipe"). Trained on
# the Makefile's four training sets like the shipped model.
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
tone:
  white_balance_share: 0.5
