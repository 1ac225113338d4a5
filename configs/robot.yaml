# KUKA KR5 goal changing (sec. III-B): d -> 100 -> d' = 2 -> 100 -> d, h = 5, l_sub = 10,
# forcing term scaled by (z_goal - z0). Five demonstrations (goals p1..p5): all of them train,
# validation is the end of every demonstration (split by time).
name: robot
seed: 0
model:
  family: vae_dmp
  latent_dim: 2
  hidden: 100
  h: 5
  n_basis: 50
  goal_scaling: delta
data:
  source: kuka
  n_steps: 76
  l_sub: 10
  batch_size: 64
  split: time
  val_fraction: 0.2
trainer:
  max_epochs: 600   # the cap; training stops earlier once converged
  plateau_tol: 1.0e-3
  plateau_patience: 10
  lr: 0.001
  anneal_epochs: 100
  check_val_every_n_epoch: 2
