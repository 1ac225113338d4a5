# The joint-space DMP baseline (eq. 1-5): fitted in closed form, no optimiser steps.
name: dmp
seed: 0
model:
  family: joint_dmp
  n_basis: 50
  alpha: 25.0
data:
  source: deepmimic
  n_steps: 70
  l_sub: 10
  batch_size: 64
  split: demo
  val_fraction: 0.2
  options: {windows: 3}
trainer:
  max_epochs: 1
  anneal_epochs: 0
tracking:
  log_checkpoint: false
