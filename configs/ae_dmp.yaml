# AE-DMP (ref. [5]): the deterministic autoencoder with the same latent DMP, d' = 5, on the same
# data and split as humanoid_5d.yaml (the comparison of Fig. 4).
name: ae_dmp
seed: 0
model:
  family: ae_dmp
  latent_dim: 5
  hidden: 200
  h: 10
  n_basis: 50
data:
  source: deepmimic
  n_steps: 70
  l_sub: 10
  batch_size: 64
  split: demo
  val_fraction: 0.2
  options: {windows: 3}
trainer:
  max_epochs: 150
  lr: 0.002
  anneal_epochs: 0
  check_val_every_n_epoch: 10
