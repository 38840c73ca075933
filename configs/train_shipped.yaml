epochs: 40
lr_step_epochs: 15
lr_gamma: 0.3
max_minutes: 36.0
