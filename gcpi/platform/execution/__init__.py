"""Running them: a run in this process or a sweep's trials on Ray Tune, the sweep kinds, the searchers, statuses, progress and trial checkpoints."""
