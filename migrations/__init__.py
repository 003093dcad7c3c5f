"""Alembic migrations of the pandr store (a package so that installs ship it)."""
