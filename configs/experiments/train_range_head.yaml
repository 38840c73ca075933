# The recipe of the model shipped until 2026-12-18 (train_crops.yaml) plus the auxiliary log-range head, in a 70-minute budget. Measured
# 2026-12-15 (with a square-root blur-smoothing ramp since reverted): test 0.798 / 0.551, Jerlov I 0.778 / 0.540
# (shipped: 0.793 / 0.542, 0.774 / 0.521), but sim2 transect 0.319 m (shipped 0.252): not shipped; see
# docs/ranging.md. Train with: reefmap train --data data/train3k --out data/model_rh --config configs/train_range_head.yaml
model:
  position_input: true
  input_stride: 2
  widths: [12, 24, 48, 96]
  range_head: true
epochs: 48
lr_step_epochs: 16
lr_gamma: 0.3
range_loss_weight: 0.5
max_minutes: 70.0
