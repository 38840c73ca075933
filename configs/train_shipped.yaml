# The shipped model's training run (`make model`): 3,000 frames of the operating envelope, <= 60 minutes on 2 cores.
model:
  position_input: true
epochs: 30
lr_step_epochs: 10
lr_gamma: 0.3
max_minutes: 60.0
