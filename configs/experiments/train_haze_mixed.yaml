# Candidate recipe (2026-12-17): configs/train_haze.yaml trained on the varied-haze frames and on the same 3,000
# terrains' frames in their water types' own haze (data/train3k, the set whose test split is the held-out
# terrains): 8,000 frames an epoch, so 32 epochs with the rate cut every 11 (about 1.4x the haze run's steps).
#   reefmap simulate dataset --out data/train3k --images 3000 --seed 1 --terrain-extent -1 9 -4 4
#   reefmap simulate dataset --out data/train3k_haze --images 3000 --seed 1 --backscatter-gain 0.5 2 --terrain-extent -1 9 -4 4
#   reefmap simulate dataset --out data/sunless1k_haze --images 1000 --seed 3 --sunless-fraction 1.0 --backscatter-gain 0.5 2 --terrain-extent -1 9 -4 4
#   reefmap simulate dataset --out data/clear1k_haze --images 1000 --seed 4 --water IA --backscatter-gain 0.5 2 --terrain-extent -1 9 -4 4
#   reefmap train --data data/train3k --data data/train3k_haze --data data/sunless1k_haze --data data/clear1k_haze \
#       --out data/model_mixed --config configs/train_haze_mixed.yaml
#   reefmap export-model data/model_mixed/best.pt --out data/mixed_export --flip-average --calibrate data/train3k \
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
max_minutes: 72.0
