-- run once by the postgres image on an empty volume: one database for Optuna, one for MLflow
-- (both use alembic_version tables, so they cannot share one database)
CREATE DATABASE mlflow;
