# Candidate recipe (2026-12-16): the pooled whole-frame recipe (configs/train_pooled36.yaml) on datasets made
# since the training terrains grew to 18 x 16 m (reefmap.sim.dataset_plan.TERRAIN_EXTENT_M: the floor no longer
# ends in view). The larger terrains take the three datasets about 26 minutes instead of 16 (measured on this
# VM), so the schedule is sized to what is left of the 90: 27 epochs, lr x0.3 every 9, 58 minutes.
#   reefmap simulate dataset --out data/x_train3k --images 3000 --seed 1
#   reefmap simulate dataset --out data/x_sunless1k --images 1000 --seed 3 --sunless-fraction 1.0
#   reefmap simulate dataset --out data/x_clear1k --images 1000 --seed 4 --water IA
#   reefmap simulate dataset --out data/x_test_water_I --images 200 --seed 99 --water I   # the unseen water
#   reefmap train --data data/x_train3k --data data/x_sunless1k --data data/x_clear1k --out data/model_wide \
#       --config configs/train_wide_terrain.yaml
#   reefmap export-model data/model_wide/best.pt --out data/wide_export --flip-average \
#       --calibrate data/x_train3k --calibrate data/x_sunless1k --calibrate data/x_clear1k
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
epochs: 27
lr_step_epochs: 9
lr_gamma: 0.3
max_minutes: 58.0
