"""Forecasts of every method on the test missions, and their metrics (train and evaluate stages)."""
