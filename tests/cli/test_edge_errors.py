"""Bad input at the edge, each case a real process: ``station serve`` / ``station record``
with a bad setting, an unusable database URL, a missing database driver, a busy port,
a misspelled or invalid device string. Each must print one line on stderr — what
is wrong and what to do — exit 2, and never show a traceback."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # ~25 processes of a few seconds each

ROOT = Path(__file__).resolve().parents[2]


def run(args: list[str], tmp_path: Path, **env: str) -> subprocess.CompletedProcess:
    full = {**os.environ, "STATION_DATA_DIR": str(tmp_path / "data"), **env}
    for var in ("STATION_CONFIG", "STATION_TOKEN", "STATION_HOST"):
        if var not in env:
            full.pop(var, None)
    return subprocess.run(
        [sys.executable, "-m", "station", *args],
        cwd=ROOT,
        env=full,
        capture_output=True,
        text=True,
        timeout=60,
    )


def one_line(proc: subprocess.CompletedProcess, *words: str) -> str:
    err = proc.stderr.strip()
    assert "Traceback" not in proc.stderr and "Traceback" not in proc.stdout
    assert proc.returncode == 2, (proc.returncode, err)
    assert len(err.splitlines()) == 1, err
    for w in words:
        assert w in err, err
    return err


@pytest.mark.parametrize(
    ("env", "words"),
    [
        ({"STATION_DATABASE_URL": "bogus://x"}, ["no database kind 'bogus'", "sqlite"]),
        ({"STATION_DATABASE_URL": "mysql://u:secret@localhost/db"},
         ["'MySQLdb'", "pip install mysqlclient"]),
        ({"STATION_DATABASE_URL": "postgresql+asyncpg://u@localhost/db"}, ["asyncio driver"]),
        ({"STATION_DATABASE_URL": "not a url"}, ["is not a database URL"]),
        ({"STATION_GRAVITY": "abc"}, ["gravity='abc'", "STATION_GRAVITY"]),
        ({"STATION_GRAVITY": "12"}, ["gravity='12'", "less than 9.9"]),
        ({"STATION_MAX_BODY_BYTES": "-1"}, ["max_body_bytes"]),
        ({"STATION_HOST": "0.0.0.0"}, ["without an API token", "STATION_TOKEN"]),
        ({"STATION_TOKEN": "short"}, ["at least 8 characters"]),
    ],
)  # fmt: skip
def test_serve_refuses_bad_settings_in_one_line(tmp_path: Path, env, words) -> None:
    err = one_line(run(["serve", "--port", "0"], tmp_path, **env), *words)
    assert "secret" not in err  # a password never reaches the terminal


@pytest.mark.parametrize(("port", "words"), [("http", ["port='http'"]), ("99999", ["65535"])])
def test_serve_refuses_a_bad_port_setting(tmp_path: Path, port, words) -> None:
    one_line(run(["serve"], tmp_path, STATION_PORT=port), "STATION_PORT", *words)


def test_serve_names_an_unknown_setting_in_the_file(tmp_path: Path) -> None:
    cfg = tmp_path / "station.toml"
    cfg.write_text("gravty = 9.81\n")
    one_line(run(["serve", "--config", str(cfg)], tmp_path), "unknown setting 'gravty'",
             "did you mean 'gravity'")  # fmt: skip


def test_serve_port_in_use_is_one_line_before_serving(tmp_path: Path) -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        proc = run(["serve", "--port", str(port)], tmp_path)
    err = one_line(proc, f"port {port}", "already in use", "--port")
    assert "serving on" not in proc.stderr + proc.stdout, err


def test_serve_database_server_down_is_one_line(tmp_path: Path) -> None:
    with socket.socket() as s:  # a port where nothing listens
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = run(["serve", "--port", "0"], tmp_path,
               STATION_DATABASE_URL=f"postgresql+psycopg://u@127.0.0.1:{port}/db")  # fmt: skip
    one_line(proc, "STATION_DATABASE_URL")


@pytest.mark.parametrize(
    ("device", "words"),
    [
        ("sim:?sede=3&bogus=1", ["unknown options 'sede' (did you mean 'seed'?)", "'bogus'",
                                 "sim options:"]),
        ("sim:?seed=", ["seed=''", "must be an integer"]),
        ("sim:?rate=fast", ["rate='fast'", "must be a number"]),
        ("serial:/dev/ttyUSB0?format=nmea", ["format='nmea'", "csv, vectornav, witmotion"]),
        ("serial:/dev/does-not-exist?format=csv", ["no serial port /dev/does-not-exist"]),
        ("mavlink:tcp:127.0.0.1:x", ["tcp:HOST:PORT"]),
        ("can:virtual", ["INTERFACE:CHANNEL"]),
        ("nosuch:thing", ["neither a device string nor a device profile"]),
    ],
)  # fmt: skip
def test_record_refuses_bad_device_strings_in_one_line(tmp_path: Path, device, words) -> None:
    proc = run(["record", device, "--duration", "1", "--output", str(tmp_path / "r.csv")],
               tmp_path)  # fmt: skip
    err = one_line(proc, *words)
    assert "invalid literal" not in err and "could not convert" not in err
