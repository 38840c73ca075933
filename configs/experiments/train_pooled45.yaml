# Candidate recipe (2026-12-16): configs/train_pooled.yaml with the longer schedule the pooled frames and flushed
# denormals make room for: 45 epochs, lr x0.3 every 15 (the pooled run stopped at 29 of 39 epochs in its budget).
#   reefmap simulate dataset --out data/train3k --images 3000 --seed 1 --terrain-extent -1 9 -4 4
#   reefmap simulate dataset --out data/sunless1k --images 1000 --seed 3 --sunless-fraction 1.0 --terrain-extent -1 9 -4 4
#   reefmap simulate dataset --out data/clear1k --images 1000 --seed 4 --water IA --terrain-extent -1 9 -4 4
#   reefmap train --data data/train3k --data data/sunless1k --data data/clear1k --out data/model_p45 \
#       --config configs/train_pooled45.yaml
# Measured (docs/experiments.md): 31 epochs in the budget (the VM's
# epochs grew from 1.7 to 3.2 min), held-out 0.845 / 0.637, Jerlov I 0.840 / 0.636; not shipped.
model:
  position_input: true
  input_stride: 4
  widths: [12, 24, 48, 96]
  range_head: true
range_loss_weight: 0.5
crop_width_px: 512
crop_height_px: 384
loss_stride_px: 4
pooled_augmentation: true
epochs: 45
lr_step_epochs: 15
lr_gamma: 0.3
max_minutes: 75.0
