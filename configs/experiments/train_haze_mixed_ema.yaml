# Candidate recipe (2026-12-18): configs/train_haze_mixed.yaml (the same four datasets, network, seed and 32-epoch
# schedule) with two changes: the weights' moving average is what is validated and kept (ema_decay 0.999, about
# 1.5 epochs of 666 steps), and the step decay is fitted to a 60-minute budget (fit_schedule_to_budget): on a
# machine too slow for 32 epochs the run is shortened with its rate cuts at the same shares, not cut off before
# them. Datasets as in configs/train_haze_mixed.yaml, then
#   reefmap train --data data/train3k --data data/train3k_haze --data data/sunless1k_haze --data data/clear1k_haze \
#       --out data/model_ema --config configs/train_haze_mixed_ema.yaml
#   reefmap export-model data/model_ema/best.pt --out data/ema_f --flip-average --calibrate data/train3k \
#       --calibrate data/train3k_haze --calibrate data/sunless1k_haze --calibrate data/clear1k_haze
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
epochs: 32
lr_step_epochs: 11
lr_gamma: 0.3
max_minutes: 60.0
fit_schedule_to_budget: true
ema_decay: 0.999
