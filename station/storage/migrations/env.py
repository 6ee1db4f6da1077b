"""Alembic environment, run programmatically by :class:`station.storage.Store`.

The Store passes its open connection in ``config.attributes["connection"]``;
from the ``alembic`` command line the URL comes from ``sqlalchemy.url`` (or
``STATION_DATABASE_URL``).
"""

from __future__ import annotations

import os

from alembic import context
from sqlalchemy import create_engine

from station.storage.models import Base

config = context.config


def _run(connection) -> None:
    context.configure(
        connection=connection,
        target_metadata=Base.metadata,
        # SQLite alters tables by copy-and-move ("batch" mode)
        render_as_batch=connection.dialect.name == "sqlite",
        compare_type=True,
    )
    with context.begin_transaction():
        context.run_migrations()


connection = config.attributes.get("connection")
if connection is not None:
    _run(connection)
else:
    url = config.get_main_option("sqlalchemy.url") or os.environ.get("STATION_DATABASE_URL")
    if not url:
        raise SystemExit("set sqlalchemy.url or STATION_DATABASE_URL")
    engine = create_engine(url)
    with engine.begin() as conn:
        _run(conn)
    engine.dispose()
