"""The store: every ORM table (tables.py), one query module per resource, ingestion, the
dataset as arrays for the worker, checkpoint files. Imports nothing of learning, services
or api (tests/test_import_rules.py)."""
