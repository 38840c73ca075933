# Candidate recipe (2026-12-16): configs/train_pooled36.yaml on the same frames (same seeds, terrains, poses, light)
# with each frame's veiling haze scaled by a gain drawn log-uniformly in [0.5, 2] (`--backscatter-gain`): the
# path-radiance gain behind B-infinity is an assumed value, and a network that sees the whole frame leans on the
# haze, which is what set the unseen Jerlov I water (half IA's backscatter) apart from the training waters.
# The terrain extent is the shipped recipe's 10 x 8 m (the generator's
# default is 18 x 16 m since 2026-12-16).
#   reefmap simulate dataset --out data/train3k_haze --images 3000 --seed 1 --backscatter-gain 0.5 2 --terrain-extent -1 9 -4 4
#   reefmap simulate dataset --out data/sunless1k_haze --images 1000 --seed 3 --sunless-fraction 1.0 --backscatter-gain 0.5 2 --terrain-extent -1 9 -4 4
#   reefmap simulate dataset --out data/clear1k_haze --images 1000 --seed 4 --water IA --backscatter-gain 0.5 2 --terrain-extent -1 9 -4 4
#   reefmap train --data data/train3k_haze --data data/sunless1k_haze --data data/clear1k_haze --out data/model_haze \
#       --config configs/train_haze.yaml
#   reefmap export-model data/model_haze/best.pt --out data/haze_export --flip-average \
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
epochs: 36
lr_step_epochs: 12
lr_gamma: 0.3
max_minutes: 72.0
