"""Hyper-parameter sweeps: Optuna studies whose trials are ``train()`` runs in MLflow."""
