# Smoke test: a tiny VAE-DMP on three clips (two walking, one jogging) for two epochs (seconds).
name: tiny
seed: 0
model:
  family: vae_dmp
  latent_dim: 2
  hidden: 16
  h: 2
  n_basis: 5
  noise_hidden: 16
  g_hidden: 8
data:
  source: deepmimic
  n_steps: 20
  l_sub: 5
  stride: 3
  batch_size: 32
  val_fraction: 0.34
  options: {clips: [humanoid3d_walk, walker/0walk_forward, humanoid3d_run]}
trainer:
  max_epochs: 2
  lr: 0.003
  anneal_epochs: 2
tracking:
  record: false
