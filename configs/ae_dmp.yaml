# AE-DMP single (ref. [5], Chen et al. 2015; Fig. 4's baseline): a denoising deep autoencoder
# (d -> 200 -> 100 -> d' = 5 -> 100 -> 200 -> d) with ONE movement type's DMP in its feature layer,
# the forcing weights being parameters of the network; no MLP_w, no noise model. One model per
# movement type: select it with data.options.classes, e.g. --data.options.classes "[kicking]".
# l_sub = n_steps: every batch holds whole movements ([5] trains on whole demonstrations), so an
# epoch has one window per demonstration; batch_size 4 gives ~4 optimiser steps an epoch (64
# would give one). The split is humanoid_single.yaml's, so the single-movement models compare.
name: ae_dmp
seed: 0
model:
  family: ae_dmp
  latent_dim: 5
  hidden: 200
  hidden2: 100
  n_basis: 50
  corruption: 0.1
  sparsity: 0.0
data:
  source: deepmimic
  n_steps: 70
  l_sub: 70
  batch_size: 4
  split: demo
  val_fraction: 0.2
  options: {classes: [walking], windows: 3}
trainer:
  max_epochs: 150
  lr: 0.002
  anneal_epochs: 0
  check_val_every_n_epoch: 10
