# Candidate recipe (2026-12-16): the shipped crop recipe (configs/train_crops.yaml) on the usual set plus
# 1,000 sunless frames lit by the lamps alone:
#   reefmap simulate dataset --out data/sunless1k --images 1000 --seed 3 --sunless-fraction 1.0 --terrain-extent -1 9 -4 4
#   reefmap train --data data/train3k --data data/sunless1k --out data/model_shipped_sunless \
#       --config configs/train_shipped_sunless.yaml
# Why: the whole-frame recipe on the same data (configs/train_sunless.yaml) scored the best held-out pixels but
# misread sim2's mid band; the crop-trained shipped model reads sim2 best but fails on sunless frames. A third
# more frames per epoch, so 40 epochs (steps every 14) in the same 75-minute budget.
# Measured (docs/experiments.md): the budget stopped it after 30 epochs on a slow VM; night frames up,
# held-out terrains and the sim2 map down. Not shipped.
model:
  position_input: true
  input_stride: 2
  widths: [12, 24, 48, 96]
epochs: 40
lr_step_epochs: 14
lr_gamma: 0.3
max_minutes: 75.0
