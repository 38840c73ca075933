# Candidate recipe (2026-12-16): configs/train_pooled.yaml with the schedule sized to what a quiet 2-core VM runs
# in the budget (whole-frame step 0.33 s, epoch 1.9 min, the first 3.8 min with the pooling): 36 epochs, lr x0.3
# every 12, 72 minutes, so that the whole recipe (the three datasets, 16 min; training; export) stays near 90 min.
#   reefmap simulate dataset --out data/train3k --images 3000 --seed 1 --terrain-extent -1 9 -4 4
#   reefmap simulate dataset --out data/sunless1k --images 1000 --seed 3 --sunless-fraction 1.0 --terrain-extent -1 9 -4 4
#   reefmap simulate dataset --out data/clear1k --images 1000 --seed 4 --water IA --terrain-extent -1 9 -4 4
#   reefmap train --data data/train3k --data data/sunless1k --data data/clear1k --out data/model_p36 \
#       --config configs/train_pooled36.yaml
#   reefmap export-model data/model_p36/best.pt --out data/p36_export --flip-average \
#       --calibrate data/train3k --calibrate data/sunless1k --calibrate data/clear1k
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
epochs: 36
lr_step_epochs: 12
lr_gamma: 0.3
max_minutes: 72.0
