# AE-DMP twin (an ablation, not ref. [5]): VAE-DMP without its noise -- the same MLP_w, latent DMP
# and l_sub training, a deterministic autoencoder, d' = 5 -- on the same data and split as
# humanoid_5d.yaml, so the two show what the variational parts add. The paper's own baseline
# "AE-DMP single" (ref. [5]) is ae_dmp.yaml.
name: ae_dmp_twin
seed: 0
model:
  family: ae_dmp_twin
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
