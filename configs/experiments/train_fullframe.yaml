# Candidate recipe (measured in docs/ranging.md): whole frames instead of 256x192 crops, so that every
# training sample shows the water, the floor and the horizon together (the range of a hazy pixel depends on
# the attenuation the whole frame shows). input_stride 4 keeps the network's cost that of a 256x192 crop at
# stride 2; the loss on a 2-px grid (loss_stride_px) cut a forward-backward step from 0.68 to 0.38 s. Binning a label image to 4 px and
# back keeps 99.8 % of its pixels, so the coarser grid costs no label detail worth having.
# Measured (docs/experiments.md): on the 4-family data held-out terrains 0.844 / 0.635 (the crop recipe 0.793 /
# 0.542), on the 5-family data 0.830 / 0.611 (crop recipe 0.796 / 0.546), blur Spearman 1.00 both times, but
# worse sim1 / sim2 maps than the crop recipe both times, so it is not the shipped recipe.
model:
  position_input: true
  input_stride: 4
  widths: [12, 24, 48, 96]
crop_width_px: 512
crop_height_px: 384
loss_stride_px: 2
epochs: 48
lr_step_epochs: 16
lr_gamma: 0.3
max_minutes: 60.0
