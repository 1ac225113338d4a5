# The training hyper-parameters of VAE-DMP 5D on the embedded DeepMimic humanoid clips, with the
# model's shape fixed (d' = 5, h = 10, l_sub = 20): learning rate, weight decay, T_a of eq. 21,
# the encoder's KL weight and the DMP's alpha. None of them changes the model's shape, so each
# worker trains 4 trials at a time as one batched model (ensemble: 4); each trial keeps its own
# MLflow child run, pruning and objective value.
#   vaedmp sweep sweeps/humanoid_training.yaml --workers 2
study: humanoid-vaedmp-training
experiment: sweep-humanoid-training

base:
  name: humanoid_training_sweep
  seed: 0
  model: {family: vae_dmp, latent_dim: 5, h: 10, alpha: 25.0, hidden: 200}
  data: {source: deepmimic, n_steps: 70, l_sub: 20, stride: 1, batch_size: 64, split: demo,
         val_fraction: 0.2}
  trainer: {max_epochs: 40, lr: 1.0e-3, anneal_epochs: 20, check_val_every_n_epoch: 1}
  tracking: {record: false, log_checkpoint: false}
overrides: []

space:
  trainer.lr: {type: float, low: 3.0e-4, high: 1.0e-2, log: true}
  trainer.weight_decay: {type: float, low: 1.0e-6, high: 1.0e-2, log: true}
  trainer.anneal_epochs: {type: int, low: 0, high: 30, step: 10}
  model.encoder_kl: {type: float, low: 0.0, high: 1.0}
  model.alpha: {type: float, low: 10.0, high: 60.0, log: true}   # beta = alpha / 4 follows

objective:
  metric: val/gen_rmse      # generation error in radians (sqrt of val/gen_mse, rad^2)
  direction: minimize

sampler: {name: tpe, seed: 0, n_startup_trials: 8}
pruner: {name: median, n_startup_trials: 4, n_warmup_steps: 8, interval_steps: 1}

n_trials: 16
timeout: 1140               # seconds: no batch starts after 19 minutes
workers: 2
ensemble: 4                 # trials per batched model in each worker
storage: sqlite:///optuna.db
heartbeat: {interval: 10, grace: 30, max_retry: 1}
