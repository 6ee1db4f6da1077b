"""Settings: TOML file < environment < explicit overrides; unsafe binds refused."""

from __future__ import annotations

from pathlib import Path

import pytest

from station.settings import SettingsError, is_loopback, load_settings


def test_defaults(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    s = load_settings(env={})
    assert s.host == "127.0.0.1" and s.port == 8000 and s.token is None
    assert s.gravity == 9.80665 and s.station_id
    assert s.data_dir == tmp_path / "data"
    assert s.resolved_database_url == f"sqlite:///{tmp_path / 'data' / 'station.db'}"
    assert s.recordings_dir == tmp_path / "data" / "recordings"


def test_toml_then_env_then_overrides(tmp_path: Path) -> None:
    cfg = tmp_path / "conf" / "station.toml"
    cfg.parent.mkdir()
    cfg.write_text(
        '[station]\ndata_dir = "bench-data"\nport = 9001\ngravity = 9.7803\nstation_id = "line-2"\n'
        'database_url = "sqlite:///x.db"\n'
    )
    s = load_settings(cfg, env={})
    assert s.port == 9001 and s.gravity == 9.7803 and s.station_id == "line-2"
    assert s.data_dir == tmp_path / "conf" / "bench-data", "relative to the settings file"
    env = {"STATION_PORT": "9002", "STATION_GRAVITY": "9.81", "STATION_TOKEN": "s3cret-token"}
    s = load_settings(cfg, env=env)
    assert (s.port, s.gravity, s.token) == (9002, 9.81, "s3cret-token")
    assert "s3cret" not in repr(s), "the token never shows in logs"
    s = load_settings(cfg, env=env, port=9003, host=None)
    assert s.port == 9003 and s.host == "127.0.0.1"
    # STATION_CONFIG names the file when --config is absent
    assert load_settings(env={"STATION_CONFIG": str(cfg)}).station_id == "line-2"


@pytest.mark.parametrize(
    ("env", "match"),
    [
        ({"STATION_PORT": "eighty"}, "port"),
        ({"STATION_GRAVITY": "98.1"}, "gravity"),
        ({"STATION_TOKEN": "short"}, "token"),
        ({"STATION_LOG_LEVEL": "chatty"}, "log_level"),
    ],
)
def test_bad_values_are_clear(env: dict[str, str], match: str) -> None:
    with pytest.raises(SettingsError, match=match) as info:
        load_settings(env=env)
    assert "STATION_" in (info.value.hint or "")


def test_bad_files(tmp_path: Path) -> None:
    with pytest.raises(SettingsError, match="not found"):
        load_settings(tmp_path / "missing.toml", env={})
    bad = tmp_path / "bad.toml"
    bad.write_text("port = [")
    with pytest.raises(SettingsError, match="not valid TOML"):
        load_settings(bad, env={})
    typo = tmp_path / "typo.toml"
    typo.write_text("prot = 1\n")
    with pytest.raises(SettingsError, match="prot"):
        load_settings(typo, env={})


@pytest.mark.parametrize(
    ("host", "loop"),
    [
        ("127.0.0.1", True),
        ("127.1.2.3", True),
        ("::1", True),
        ("[::1]", True),
        ("localhost", True),
        ("0.0.0.0", False),
        ("::", False),
        ("192.168.1.5", False),
        ("bench.example", False),
    ],
)
def test_loopback(host: str, loop: bool) -> None:
    assert is_loopback(host) is loop


def test_bind_refused_without_token() -> None:
    load_settings(env={}).check_bind()
    with pytest.raises(SettingsError, match="without an API token") as info:
        load_settings(env={"STATION_HOST": "0.0.0.0"}).check_bind()
    assert "STATION_TOKEN" in info.value.hint
    load_settings(env={"STATION_HOST": "0.0.0.0", "STATION_TOKEN": "long-enough"}).check_bind()


def test_the_ended_sessions_kept_in_memory_are_a_setting(tmp_path: Path) -> None:
    """STATION_KEEP_ENDED_SESSIONS bounds the manager's store of ended sessions (its
    memory over a long day); the oldest ended go first, live ones always stay."""
    from types import SimpleNamespace

    from station.api.services import build_manager

    s = load_settings(env={"STATION_KEEP_ENDED_SESSIONS": "2", "STATION_DATA_DIR": str(tmp_path)})
    assert s.keep_ended_sessions == 2
    manager = build_manager(s, store=None)
    assert manager.keep_ended == 2
    compacted: list[str] = []

    def fake(sid: str, live: bool) -> SimpleNamespace:
        return SimpleNamespace(id=sid, live=live, compact=lambda: compacted.append(sid))

    manager._sessions = {
        sid: fake(sid, live)
        for sid, live in [("a", False), ("b", True), ("c", False), ("d", False), ("e", False)]
    }
    manager._prune()
    assert list(manager._sessions) == ["b", "d", "e"]
    with pytest.raises(SettingsError, match="keep_ended_sessions"):
        load_settings(env={"STATION_KEEP_ENDED_SESSIONS": "0"})
