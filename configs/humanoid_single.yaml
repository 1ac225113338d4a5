# VAE-DMP single (sec. III-A1): one model per movement type, 120 hidden units, d' = 5.
# Select the movement type with data.options.classes, e.g. --data.options.classes "[kicking]".
name: humanoid_single
seed: 0
model:
  family: vae_dmp_single
  latent_dim: 5
  h: 10
  n_basis: 50
data:
  source: deepmimic
  n_steps: 70
  l_sub: 10
  batch_size: 64
  split: demo
  val_fraction: 0.2
  options: {classes: [walking], windows: 3}
trainer:
  max_epochs: 300   # the cap; training stops earlier once converged
  plateau_tol: 1.0e-3
  plateau_patience: 10
  lr: 0.002
  anneal_epochs: 30
  check_val_every_n_epoch: 2
