# The recipe of the model shipped until 2026-12-18 (`configs/train_crops.yaml`: same data, seeds, widths, 60-minute budget) with the camera's
# tilt as an input (`tilt_input`): each pixel's ray depression below the horizontal, from the camera pitch of the
# frame (frames.csv) and the dataset's intrinsics. See docs/ranging.md, "Camera tilt input".
model:
  position_input: true
  tilt_input: true
  input_stride: 2
  widths: [12, 24, 48, 96]
epochs: 48
lr_step_epochs: 16
lr_gamma: 0.3
max_minutes: 60.0
