# VAE-DMP 7D (sec. III-A1): all DeepMimic default movement types in one model.
# Architecture of the paper: d -> 200 -> d' -> 200 -> d, MLP_w with h = 10, K = 50 basis functions.
name: humanoid_7d
seed: 0
model:
  family: vae_dmp
  latent_dim: 7
  hidden: 200
  h: 10
  n_basis: 50
data:
  source: deepmimic
  n_steps: 70
  l_sub: 10
  stride: 1
  batch_size: 64
  split: demo
  val_fraction: 0.2
  options: {windows: 3}
trainer:
  max_epochs: 300   # the cap; training stops earlier once converged
  plateau_tol: 1.0e-3
  plateau_patience: 10
  lr: 0.002
  anneal_epochs: 30
  grad_clip: 10.0
  check_val_every_n_epoch: 2
tracking:
  record: true
  log_checkpoint: true
