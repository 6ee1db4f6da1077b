"""Alembic migrations of the station database; run by ``Store`` on open."""
