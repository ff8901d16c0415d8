"""The platform: config, RunContext, sweeps, search, the MLflow ledger, resume and the CLI."""
