# VAE-DMP on the embedded DeepMimic humanoid clips: the paper's grid-searched hyper-parameters
# (sec. III-A: l_sub, d', h, alpha; plus learning rate and T_a of eq. 21) searched with TPE and
# median pruning. Sized for 20 trials in < 20 minutes with 2 workers on 2 CPU cores:
#   vaedmp sweep sweeps/humanoid.yaml --workers 2
# Other storages: --storage journal:///tmp/humanoid.log | postgresql://user:pass@host/db
study: humanoid-vaedmp
experiment: sweep-humanoid

base:                       # the training config (a path such as ../configs/x.yaml works too)
  name: humanoid_sweep
  seed: 0
  model: {family: vae_dmp, latent_dim: 5, h: 10, alpha: 25.0, hidden: 200}
  data: {source: deepmimic, n_steps: 70, l_sub: 20, stride: 1, batch_size: 64, split: demo,
         val_fraction: 0.2}
  trainer: {max_epochs: 40, lr: 1.0e-3, anneal_epochs: 20, check_val_every_n_epoch: 1}
  tracking: {record: false, log_checkpoint: false}
overrides: []

space:
  data.l_sub: {type: int, low: 10, high: 50, step: 10}
  model.latent_dim: {type: int, low: 2, high: 10}
  model.h: {type: int, low: 3, high: 20}
  model.alpha: {type: float, low: 5.0, high: 60.0, log: true}
  trainer.lr: {type: float, low: 3.0e-4, high: 1.0e-2, log: true}
  trainer.anneal_epochs: {type: int, low: 0, high: 30, step: 10}

objective:
  metric: val/gen_rmse      # generation error in radians (sqrt of val/gen_mse, rad^2)
  direction: minimize
  train_time: false         # true: also minimise training seconds (then pruner: none)

sampler: {name: tpe, seed: 0, n_startup_trials: 6}
pruner: {name: median, n_startup_trials: 4, n_warmup_steps: 8, interval_steps: 1}

n_trials: 20
timeout: 1140               # seconds: no trial starts after 19 minutes
workers: 2
storage: sqlite:///optuna.db
heartbeat: {interval: 10, grace: 30, max_retry: 1}
