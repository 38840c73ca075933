# Candidate recipe (2026-12-16): the sunless whole-frame recipe (configs/train_sunless.yaml) with 1,000 more
# frames in clear oceanic water and the loss on the network's own 4-px output grid:
#   reefmap simulate dataset --out data/sunless1k --images 1000 --seed 3 --sunless-fraction 1.0 --terrain-extent -1 9 -4 4
#   reefmap simulate dataset --out data/clear1k --images 1000 --seed 4 --water IA --terrain-extent -1 9 -4 4
#   reefmap train --data data/train3k --data data/sunless1k --data data/clear1k --out data/model_sunless_clear \
#       --config configs/train_sunless_clear.yaml
# Why: the whole-frame models lose 0.02 accuracy in Jerlov I water, which has almost no backscatter (the haze
# cue they lean on is missing); IA, the nearest training type, was an eighth of the frames. The loss at
# loss_stride_px 4 needs no upsampling of the logits: network and loss take 0.23-0.29 s a step instead of
# 0.44-0.51 s (batch 12, this VM), which pays for the larger set. Results in docs/ranging.md.
model:
  position_input: true
  input_stride: 4
  widths: [12, 24, 48, 96]
  range_head: true
range_loss_weight: 0.5
crop_width_px: 512
crop_height_px: 384
loss_stride_px: 4
epochs: 27
lr_step_epochs: 9
lr_gamma: 0.3
max_minutes: 75.0
