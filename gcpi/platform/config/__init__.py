"""What a run, a sweep, a study and a pipeline are: the YAML models, their loading with errors at the key and line, the expansion into trials."""
