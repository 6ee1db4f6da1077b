"""``station serve``: the calibration service (DESIGN sections 6, 7).

Settings: ``--config`` TOML / ``STATION_*`` variables / these options (which win).
Refuses to listen on a non-loopback address without ``STATION_TOKEN``.
"""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "serve",
        help="run the calibration service (HTTP API, bench page, stored records)",
        description="Run the calibration service. Settings come from --config (TOML), then the "
        "STATION_* environment variables, then these options. Binding to anything but loopback "
        "needs STATION_TOKEN.",
    )
    parser.add_argument("--host", help="address to listen on (default 127.0.0.1, STATION_HOST)")
    parser.add_argument(
        "--port", type=int, help="TCP port (default 8000, STATION_PORT; 0 = any free)"
    )
    parser.add_argument("--config", help="settings TOML file (STATION_CONFIG)")
    parser.add_argument("--data-dir", help="data folder: database, recordings (STATION_DATA_DIR)")
    parser.add_argument("--database-url", help="SQLAlchemy URL (STATION_DATABASE_URL)")
    parser.add_argument(
        "--log-level", choices=("critical", "error", "warning", "info", "debug"), default=None
    )
    parser.set_defaults(func=run)


def bind_socket(host: str, port: int):  # -> socket.socket
    """Bind the listening socket before anything claims to be serving.

    Raises SettingsError (one line, exit 2) when the address is in use, not
    this machine's, or needs privileges."""
    import errno
    import socket

    from station.settings import SettingsError

    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as exc:
        raise SettingsError(
            f"cannot listen on {host!r}: {exc.strerror}", hint="check --host / STATION_HOST"
        ) from None
    family, _, _, _, addr = infos[0]
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as uvicorn: TIME_WAIT is fine
    try:
        sock.bind(addr)
        sock.listen(2048)
    except OSError as exc:
        sock.close()
        if exc.errno == errno.EADDRINUSE:
            raise SettingsError(
                f"port {port} on {host} is already in use (another station or program)",
                hint="stop it, or choose another port with --port / STATION_PORT (0: any free)",
            ) from None
        if exc.errno == errno.EACCES:
            raise SettingsError(
                f"not allowed to listen on {host} port {port}",
                hint="ports below 1024 need privileges: use e.g. --port 8000",
            ) from None
        raise SettingsError(
            f"cannot listen on {host} port {port}: {exc.strerror or exc}",
            hint="check --host / STATION_HOST (an address of this machine) and --port",
        ) from None
    sock.set_inheritable(True)
    return sock


def run(args: argparse.Namespace) -> int:
    import logging
    import sys

    from station.memory import limit_arenas

    # before any session, reader or server thread allocates: see station/memory.py
    arenas = limit_arenas()

    from station.settings import load_settings

    settings = load_settings(
        args.config,
        host=args.host,
        port=args.port,
        data_dir=args.data_dir,
        database_url=args.database_url,
        log_level=args.log_level,
    )
    settings.check_bind()  # SettingsError → "station serve: error: ..." and exit 2
    settings.check_database()  # an unusable URL or a missing driver: one line, exit 2
    sock = bind_socket(settings.host, settings.port)  # the port in use: one line, exit 2

    logging.getLogger("alembic").setLevel(logging.WARNING)  # migrations: quiet unless wrong

    import uvicorn  # heavy imports only once the settings are known to be usable

    from station.api import create_app
    from station.storage import Store

    logging.basicConfig(
        level=settings.log_level.upper() if settings.log_level != "trace" else "DEBUG",
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    # open (and migrate) the database before serving: a bad URL or a server that is
    # down is a one-line error and exit 2, not a traceback from the app's start-up
    try:
        store = Store(settings.resolved_database_url)
    except BaseException:
        sock.close()
        raise
    app = create_app(settings, store=store)
    config = uvicorn.Config(
        app,
        host=settings.host,
        port=settings.port,
        log_level=settings.log_level,
        timeout_graceful_shutdown=10,
        # the station's own guard checks sizes; keep the server's limits modest too
        limit_concurrency=200,
        h11_max_incomplete_event_size=64 * 1024,
        server_header=False,
    )
    services = app.state.services

    class StationServer(uvicorn.Server):
        async def shutdown(self, sockets=None) -> None:  # type: ignore[no-untyped-def]
            # end the event streams first: the server waits for open responses
            services.begin_close()
            await super().shutdown(sockets)

    server = StationServer(config)
    port = sock.getsockname()[1]
    logging.getLogger("station.memory").info("malloc arenas capped at %s", arenas)
    print(
        f"station: serving on {settings.host} port {port}, http://{settings.host}:{port}/ "
        f"(data {settings.data_dir}, token {'set' if settings.token else 'not set'})",
        file=sys.stderr,
        flush=True,
    )
    try:
        server.run(sockets=[sock])
    finally:
        store.close()
        sock.close()
    return 0 if server.started else 1
