# The training run of the model shipped until 2026-12-18 (`make model` then): 3,000 frames of the operating envelope, <= 60 minutes on 2 cores.
# A half-resolution encoder (input_stride 2) with wider stages: each layer is 4x cheaper, which buys 2.25x the
# width and about 40 epochs in the budget (the K = [8, 16, 32, 64] full-resolution network underfit in 24).
model:
  position_input: true
  input_stride: 2
  widths: [12, 24, 48, 96]
epochs: 48
lr_step_epochs: 16
lr_gamma: 0.3
max_minutes: 60.0
