# The recipe of the model shipped until 2026-12-18 (`configs/train_crops.yaml`: same data, seeds, widths, 60-minute budget) without the
# pixel-position input. With the two position channels a network can read a range band's place in the frame
# from where it is in the frame, which over a flat floor seen from the training envelope is most of the answer
# and over a swell is the wrong answer (the bands bulge over each crest). Without them a 256x192 training crop
# does not know where in the frame it lies, so the network has to read range from what it sees: haze, colour,
# texture and the layout inside its receptive field. See docs/experiments.md.
model:
  position_input: false
  input_stride: 2
  widths: [12, 24, 48, 96]
epochs: 48
lr_step_epochs: 16
lr_gamma: 0.3
max_minutes: 60.0
