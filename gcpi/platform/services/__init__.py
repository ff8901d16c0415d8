"""What a running phase is given: its context (checkpoints, metrics, artifacts), the workdir, storage for datasets, checkpoint files and run names."""
