epochs: 24
lr_step_epochs: 9
max_minutes: 58.0
