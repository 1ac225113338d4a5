# The frame-wise VAE without time (the comparison of Fig. 6): reconstruction only, no generation.
name: vae
seed: 0
model:
  family: vae
  latent_dim: 2
  hidden: 200
data:
  source: deepmimic
  n_steps: 70
  l_sub: 10
  batch_size: 64
  split: demo
  val_fraction: 0.2
  options: {windows: 3}
trainer:
  max_epochs: 300   # the cap; training stops earlier once converged
  plateau_tol: 1.0e-3
  plateau_patience: 10
  lr: 0.001
  anneal_epochs: 20
  check_val_every_n_epoch: 2
