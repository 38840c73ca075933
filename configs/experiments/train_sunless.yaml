# Candidate recipe (2026-12-15): the whole-frame + range-head recipe (configs/train_fullframe_range_head.yaml)
# trained on the usual set plus 1,000 sunless frames lit by the lamps alone:
#   reefmap simulate dataset --out data/sunless1k --images 1000 --seed 3 --sunless-fraction 1.0 --terrain-extent -1 9 -4 4
#   reefmap train --data data/train3k --data data/sunless1k --out data/model_sunless --config configs/train_sunless.yaml
# Why: that model misread sim2 (sunlit) but read the same frames re-rendered without the sun better than the
# shipped model; every training frame had the sun on. Results in docs/ranging.md. The measured run had an
# 80-minute budget and took 81 min for the 48 epochs on a VM that slowed from 1.2 to 2.2 min per epoch; at the
# usual speed the 48 epochs take about an hour, and 75 min keeps the whole recipe inside 90.
model:
  position_input: true
  input_stride: 4
  widths: [12, 24, 48, 96]
  range_head: true
range_loss_weight: 0.5
crop_width_px: 512
crop_height_px: 384
loss_stride_px: 2
epochs: 48
lr_step_epochs: 16
lr_gamma: 0.3
max_minutes: 75.0
