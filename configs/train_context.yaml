# The recipe of the model shipped until 2026-12-18 (configs/train_crops.yaml) with the frame-context branch (ERFNetConfig.frame_context):
# crops at input stride 2 as before, plus a small encoder of the whole frame's 64x48 thumbnail whose summary
# enters the network as input channels and as a scale and shift of the deepest features.
model:
  position_input: true
  input_stride: 2
  widths: [12, 24, 48, 96]
  frame_context: true
epochs: 48
lr_step_epochs: 16
lr_gamma: 0.3
max_minutes: 60.0
# Measured (2026-12-15, 5-family data, docs/ranging.md "Frame context"): 42 epochs, best validation mIoU 0.588
# (shipped run 0.553); held-out terrains 0.815 / 0.582, Jerlov I 0.784 / 0.543; sim1 transect 0.292 m (over the
# 0.25 m target), sim2 0.268 m. Not shipped.
