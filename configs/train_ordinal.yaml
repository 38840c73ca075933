# The recipe of the model shipped until 2026-12-18 (`configs/train_crops.yaml`: same data, seeds, widths, 60-minute budget) with the ordinal
# loss beside the focal loss (`ordinal_loss_weight`, `reefmap.ranging.losses`): the focal binary
# cross-entropy of P(range beyond each of the 2, 3 and 4 m edges), so that a pixel read two classes off costs
# two edges. The network, its export and calibration are unchanged. See docs/ranging.md, "Ordinal loss".
model:
  position_input: true
  input_stride: 2
  widths: [12, 24, 48, 96]
epochs: 48
lr_step_epochs: 16
lr_gamma: 0.3
max_minutes: 60.0
ordinal_loss_weight: 1.0
