"""Station settings: a TOML file plus ``STATION_*`` environment variables (which win).

The TOML file is named by ``--config`` or ``STATION_CONFIG``. Keys may sit at the
top level or in a ``[station]`` table, spelled as the field names below
(``data_dir``, ``database_url``, ``host``, ``port``, ``token``, ``gravity``,
``station_id``, ``configs_dir``, ``web_dir``, ``max_body_bytes``, ...).

Environment variables: ``STATION_DATA_DIR``, ``STATION_DATABASE_URL``,
``STATION_HOST``, ``STATION_PORT``, ``STATION_TOKEN``, ``STATION_GRAVITY``,
``STATION_ID``, ``STATION_CONFIGS_DIR``, ``STATION_WEB_DIR``,
``STATION_MAX_BODY_BYTES``, ``STATION_LOG_LEVEL``, ``STATION_KEEP_ENDED_SESSIONS``.

Precedence, lowest first: defaults < TOML file < environment < explicit
overrides (the command line's ``--host`` etc.).
"""

from __future__ import annotations

import ipaddress
import os
import socket
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from station.errors import StationError

#: the repository (or install) root: configs/ and web/ are looked up beside station/
_ROOT = Path(__file__).resolve().parents[1]

#: environment variable → field name
ENV_VARS: dict[str, str] = {
    "STATION_DATA_DIR": "data_dir",
    "STATION_DATABASE_URL": "database_url",
    "STATION_HOST": "host",
    "STATION_PORT": "port",
    "STATION_TOKEN": "token",
    "STATION_GRAVITY": "gravity",
    "STATION_ID": "station_id",
    "STATION_CONFIGS_DIR": "configs_dir",
    "STATION_WEB_DIR": "web_dir",
    "STATION_MAX_BODY_BYTES": "max_body_bytes",
    "STATION_LOG_LEVEL": "log_level",
    "STATION_KEEP_ENDED_SESSIONS": "keep_ended_sessions",
}

LOOPBACK_NAMES = frozenset({"localhost", "ip6-localhost", "ip6-loopback"})


class SettingsError(StationError):
    """The settings cannot be used as given (bad file, bad value, unsafe bind)."""

    code = "bad_settings"


def _default_configs_dir() -> Path:
    here = Path.cwd() / "configs"
    return here if here.is_dir() else _ROOT / "configs"


def _default_web_dir() -> Path:
    here = Path.cwd() / "web"
    return here if here.is_dir() else _ROOT / "web"


class Settings(BaseModel):
    """Everything the service needs to start. Paths are absolute after loading."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    data_dir: Path = Field(default=Path("data"), description="data folder: database, recordings")
    database_url: str | None = Field(
        default=None, description="SQLAlchemy URL; default SQLite file station.db in data_dir"
    )
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=0, le=65535)
    token: str | None = Field(default=None, repr=False, description="API token (Bearer)")
    gravity: float = Field(default=9.80665, gt=9.7, lt=9.9, description="local g, m/s²")
    station_id: str = Field(default_factory=socket.gethostname, min_length=1, max_length=200)
    configs_dir: Path = Field(default_factory=_default_configs_dir)
    web_dir: Path = Field(default_factory=_default_web_dir)
    max_body_bytes: int = Field(default=64 * 1024, ge=1024, le=16 * 1024 * 1024)
    log_level: str = "info"
    #: seconds between SSE keep-alive comments
    sse_keepalive_s: float = Field(default=15.0, gt=0, le=300)
    #: ended sessions kept in memory for the page and the API (about 0.4 MB each; their
    #: records stay in the database): the bound of the station's memory over a long day
    keep_ended_sessions: int = Field(default=200, ge=1, le=100_000)

    @field_validator("token")
    @classmethod
    def _token_not_blank(cls, value: str | None) -> str | None:
        if value is None or value == "":
            return None
        if len(value) < 8:
            raise ValueError("the API token must be at least 8 characters")
        return value

    @field_validator("log_level")
    @classmethod
    def _level(cls, value: str) -> str:
        value = value.lower()
        if value not in ("critical", "error", "warning", "info", "debug", "trace"):
            raise ValueError("log_level must be one of critical, error, warning, info, debug")
        return value

    @field_validator("database_url")
    @classmethod
    def _database_url(cls, value: str | None) -> str | None:
        if value is None or value.strip() == "":
            return None
        return value.strip()

    # ------------------------------------------------------------------ derived
    @property
    def resolved_database_url(self) -> str:
        """The database URL, defaulting to SQLite ``station.db`` in the data folder."""
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'station.db').as_posix()}"

    @property
    def recordings_dir(self) -> Path:
        return self.data_dir / "recordings"

    @property
    def devices_dir(self) -> Path:
        return self.configs_dir / "devices"

    @property
    def plans_dir(self) -> Path:
        return self.configs_dir / "plans"

    @property
    def loopback(self) -> bool:
        return is_loopback(self.host)

    def check_database(self) -> None:
        """The database URL names a database the station can open (SettingsError)."""
        check_database_url(self.resolved_database_url)

    def check_bind(self) -> None:
        """Refuse a non-loopback bind without a token (DESIGN section 6)."""
        if not self.loopback and not self.token:
            raise SettingsError(
                f"refusing to listen on {self.host!r} without an API token",
                hint="set STATION_TOKEN (clients then send 'Authorization: Bearer TOKEN'), "
                "or bind to 127.0.0.1",
            )


#: DB-API module → what to install for it (the station's own engine is synchronous)
_DBAPI_PACKAGES = {
    "psycopg": "psycopg[binary]",
    "psycopg2": "psycopg2-binary",
    "MySQLdb": "mysqlclient",
    "pymysql": "PyMySQL",
    "mysql": "mysql-connector-python",
    "pg8000": "pg8000",
    "oracledb": "oracledb",
    "pyodbc": "pyodbc",
}
_URL_EXAMPLES = "sqlite:///data/station.db or postgresql+psycopg://user:password@host/db"


def _redact(url: str) -> str:
    """The URL without its password (for messages)."""
    try:
        from sqlalchemy.engine import make_url

        return make_url(url).render_as_string(hide_password=True)
    except Exception:  # not even a URL: show it as given, it holds no parsable password
        return url


def check_database_url(url: str) -> None:
    """Refuse a database URL the station cannot use, in one line naming the fix.

    Checks the URL's syntax, that SQLAlchemy knows its dialect, that the dialect
    is synchronous and that its DB-API driver is installed. Connecting (a server
    that is down, a wrong password) is the store's job. Raises SettingsError.
    """
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import ArgumentError, NoSuchModuleError

    shown = _redact(url)
    try:
        parsed = make_url(url)
    except ArgumentError:
        raise SettingsError(
            f"database URL {shown!r} is not a database URL",
            hint=f"set STATION_DATABASE_URL to e.g. {_URL_EXAMPLES}",
        ) from None
    try:
        dialect = parsed.get_dialect()
    except NoSuchModuleError:
        raise SettingsError(
            f"database URL {shown!r}: no database kind {parsed.drivername!r}",
            hint=f"use sqlite or postgresql, e.g. {_URL_EXAMPLES}",
        ) from None
    if getattr(dialect, "is_async", False):
        raise SettingsError(
            f"database URL {shown!r}: {parsed.drivername!r} is an asyncio driver",
            hint=f"the station needs a synchronous driver, e.g. {_URL_EXAMPLES}",
        )
    try:
        dialect.import_dbapi()
    except ImportError as exc:
        module = (getattr(exc, "name", None) or str(exc)).split(".")[0]
        package = _DBAPI_PACKAGES.get(module, module)
        raise SettingsError(
            f"database URL {shown!r} needs the Python driver {module!r}, which is not installed",
            hint=f"install it (pip install {package}) or use another URL, e.g. {_URL_EXAMPLES}",
        ) from None


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and the loopback host names; anything else is not."""
    host = host.strip().strip("[]").lower()
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # another name: it may resolve anywhere, so it is not trusted


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise SettingsError(
            f"settings file {str(path)!r} not found", hint="check --config / STATION_CONFIG"
        ) from None
    except tomllib.TOMLDecodeError as exc:
        raise SettingsError(f"settings file {str(path)!r} is not valid TOML: {exc}") from None
    table = data.get("station", data)
    if not isinstance(table, dict):
        raise SettingsError(f"settings file {str(path)!r}: [station] must be a table")
    # other tables (if any) belong to other tools: only plain keys are settings
    return {k: v for k, v in table.items() if not isinstance(v, dict)}


def load_settings(
    config: str | Path | None = None,
    *,
    env: Mapping[str, str] | None = None,
    **overrides: Any,
) -> Settings:
    """Build the settings: defaults < TOML file < environment < ``overrides``.

    ``config`` defaults to ``$STATION_CONFIG``. ``overrides`` whose value is
    None are ignored (so argparse defaults of None fall through). Relative
    paths are resolved against the current directory (for the TOML file's
    paths: against the file's folder).
    """
    env = os.environ if env is None else env
    values: dict[str, Any] = {}
    config = config or env.get("STATION_CONFIG") or None
    base = Path.cwd()
    if config:
        path = Path(config).expanduser()
        values.update(_read_toml(path))
        base = path.resolve().parent
        for key in ("data_dir", "configs_dir", "web_dir"):
            if key in values and isinstance(values[key], str):
                values[key] = (base / Path(values[key]).expanduser()).resolve()
    for var, key in ENV_VARS.items():
        if var in env and env[var] != "":
            values[key] = env[var]
    values.update({k: v for k, v in overrides.items() if v is not None})
    try:
        settings = Settings(**values)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ())) or "settings"
        env_name = next((v for v, k in ENV_VARS.items() if k == where), None)
        if first.get("type") == "extra_forbidden":
            import difflib

            close = difflib.get_close_matches(where, Settings.model_fields, n=1, cutoff=0.6)
            raise SettingsError(
                f"unknown setting {where!r}" + (f" (did you mean {close[0]!r}?)" if close else ""),
                hint="settings: " + ", ".join(sorted(Settings.model_fields)),
            ) from None
        given = first.get("input")
        shown = "" if where == "token" or isinstance(given, dict) else f"={given!r}"
        msg = str(first.get("msg", "invalid")).replace("Value error, ", "")
        raise SettingsError(
            f"bad setting {where}{shown}: {msg[:1].lower() + msg[1:]}",
            hint=f"check {env_name} or the settings file"
            if env_name
            else "check the settings file",
        ) from None
    resolved = {
        key: Path(getattr(settings, key)).expanduser().resolve()
        for key in ("data_dir", "configs_dir", "web_dir")
    }
    return settings.model_copy(update=resolved)
