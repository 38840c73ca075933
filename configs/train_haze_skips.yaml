# Candidate recipe (2026-12-17): configs/train_haze.yaml with additive skip connections from each encoder stage to
# the decoder (`skip_connections: true`, no parameters); the same data, seeds and draws otherwise.
#   reefmap simulate dataset --out data/train3k_haze --images 3000 --seed 1 --backscatter-gain 0.5 2 --terrain-extent -1 9 -4 4
#   reefmap simulate dataset --out data/sunless1k_haze --images 1000 --seed 3 --sunless-fraction 1.0 --backscatter-gain 0.5 2 --terrain-extent -1 9 -4 4
#   reefmap simulate dataset --out data/clear1k_haze --images 1000 --seed 4 --water IA --backscatter-gain 0.5 2 --terrain-extent -1 9 -4 4
#   reefmap train --data data/train3k_haze --data data/sunless1k_haze --data data/clear1k_haze --out data/model_skips \
#       --config configs/train_haze_skips.yaml
#   reefmap export-model data/model_skips/best.pt --out data/skips_export --flip-average \
#       --calibrate data/train3k_haze --calibrate data/sunless1k_haze --calibrate data/clear1k_haze
model:
  position_input: true
  input_stride: 4
  widths: [12, 24, 48, 96]
  range_head: true
  skip_connections: true
range_loss_weight: 0.5
crop_width_px: 512
crop_height_px: 384
loss_stride_px: 4
pooled_augmentation: true
epochs: 36
lr_step_epochs: 12
lr_gamma: 0.3
max_minutes: 72.0
