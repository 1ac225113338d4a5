"""Figures and Rerun recordings of data sets, trained models and experiments."""
