"""ST-BeamsNet experiment pipeline: the library behind the DVC stages in pipeline/ (docs/architecture.md)."""
