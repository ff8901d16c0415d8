"""The MLflow ledger: writing runs (tracking), reading them back (rows), and the reports built on it."""
