"""Training, evaluation, MLflow tracking and run artifacts (``vaedmp.train``)."""
