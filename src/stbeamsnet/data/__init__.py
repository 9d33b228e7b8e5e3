"""Simulate, ingest, dataset and split stages: raw logs to the samples and folds every model sees."""
