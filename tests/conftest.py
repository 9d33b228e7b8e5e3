"""Shared test set-up: tests/ is on sys.path, so test modules import the helpers in tables.py."""
