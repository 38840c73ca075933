# Candidate recipe (2026-12-16): configs/train_sunless_clear.yaml with the block contrast channels
# (`contrast_input`: each 4x4 input block's standard deviation beside its mean):
#   reefmap simulate dataset --out data/sunless1k --images 1000 --seed 3 --sunless-fraction 1.0 --terrain-extent -1 9 -4 4
#   reefmap simulate dataset --out data/clear1k --images 1000 --seed 4 --water IA --terrain-extent -1 9 -4 4
#   reefmap train --data data/train3k --data data/sunless1k --data data/clear1k --out data/model_contrast \
#       --config configs/train_contrast.yaml
# Why: the whole-frame networks underfit (as good on training frames as on validation ones), and the 4x4 input
# pooling throws away the image detail, which is a range cue of its own (contrast falls and texture shrinks
# with range). The statistics cost 0.03 s of a 0.41 s step. Measured 2026-12-16 (docs/ranging.md, "Block contrast
# channels"): stopped after 11 epochs, training loss and validation scores those of the recipe without them.
model:
  position_input: true
  input_stride: 4
  widths: [12, 24, 48, 96]
  range_head: true
  contrast_input: true
range_loss_weight: 0.5
crop_width_px: 512
crop_height_px: 384
loss_stride_px: 4
epochs: 27
lr_step_epochs: 9
lr_gamma: 0.3
max_minutes: 75.0
