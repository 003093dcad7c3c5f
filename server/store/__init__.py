"""The offline experience store: ORM models, queries, ingestion, arrays for learning."""
