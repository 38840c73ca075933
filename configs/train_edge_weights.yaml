# The recipe of the model shipped until 2026-12-18 (`configs/train_crops.yaml`: same data, seeds, widths, 60-minute budget) with the pixels
# near a true class change weighing 4x in the loss (`edge_loss_gain`, `reefmap.ranging.losses.
# edge_pixel_weights`). On the sim2 frames every trained model drew nearly straight bands where the true ones
# bulge over the crests (edge row gain within frames 0.0-0.3, `reefmap evaluate model`): the loss is a mean
# over pixels, and a straight band loses only the bulge's few rows. An 8 px band (rounded out to 4 px blocks)
# holds about a fifth of the training pixels. See docs/ranging.md, "Edge-weighted loss".
model:
  position_input: true
  input_stride: 2
  widths: [12, 24, 48, 96]
epochs: 48
lr_step_epochs: 16
lr_gamma: 0.3
max_minutes: 60.0
edge_loss_gain: 3.0
edge_loss_radius_px: 8
