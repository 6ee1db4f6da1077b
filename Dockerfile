# The calibration station service (DESIGN sections 6-8).
#
#   docker build -t imu-station .
#   docker run -p 8000:8000 -v station-data:/data -e STATION_TOKEN=... -e STATION_ID=bench-1 imu-station
#
# The container listens on 0.0.0.0, so the station refuses to start without
# STATION_TOKEN (clients then send "Authorization: Bearer TOKEN" on every
# POST). Set STATION_ID to a stable name: it marks this station's rows in a
# shared database and finds its interrupted sessions after a restart (the
# container's hostname changes on every run). STATION_DATABASE_URL may point
# at PostgreSQL (postgresql+psycopg://user:pass@host/db); the default is SQLite
# in the /data volume, beside the session recordings. Line events: set
# STATION_WEBHOOK_URL (signed with STATION_TOKEN) and/or STATION_MQTT_URL; their
# queues live in /data/outbox, so events survive a container restart.
# MALLOC_ARENA_MAX=2: few malloc arenas, so memory stays flat over a day of sessions
# (station/memory.py).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    STATION_DATA_DIR=/data \
    STATION_CONFIGS_DIR=/app/configs \
    STATION_WEB_DIR=/app/web \
    STATION_PORT=8000 \
    MALLOC_ARENA_MAX=2

# an unprivileged user owning only the data folder
RUN useradd --system --create-home --uid 10001 --user-group station \
    && mkdir -p /data /app \
    && chown station:station /data

# dependencies first, at the exact versions and hashes of requirements.lock (the
# set CI tests; see docs/line.md to update it): cached while only the code changes.
# The lock is universal (uv pip compile --universal): its markers pick Linux wheels.
COPY requirements.lock /tmp/requirements.lock
RUN pip install --quiet "pip==26.3.1" \
    && pip install --quiet --require-hashes -r /tmp/requirements.lock \
    && rm /tmp/requirements.lock

# then the station itself, resolving nothing again (everything is pinned above)
COPY pyproject.toml README.md /src/
COPY station /src/station
COPY drivers /src/drivers
RUN pip install --quiet --no-deps /src && rm -rf /src

COPY configs /app/configs
COPY web /app/web

USER 10001:10001
WORKDIR /app
VOLUME ["/data"]
EXPOSE 8000

# slim has no curl: ask /healthz with the standard library (200 = up, database reachable)
HEALTHCHECK --interval=30s --timeout=5s --start-period=30s --retries=3 \
    CMD ["python", "-c", "import os, sys, urllib.request; r = urllib.request.urlopen('http://127.0.0.1:%s/healthz' % os.environ.get('STATION_PORT', '8000'), timeout=4); sys.exit(0 if r.status == 200 else 1)"]

# exec form: the server is PID 1 and gets SIGTERM for a graceful shutdown
CMD ["station", "serve", "--host", "0.0.0.0"]
