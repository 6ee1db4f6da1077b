"""Store on SQLite and on PostgreSQL (docs/contracts.md section 7)."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from service_fakes import make_record

from station.storage import INTERRUPTED_ERROR, StorageError, Store
from station.storage.models import OUTCOMES, Base
from station.storage.values import COLUMNS

HEAD = "0002"


def test_migrates_to_head_and_models_match_migrations(store: Store) -> None:
    assert store.schema_revision() == HEAD
    with store.engine.connect() as conn:
        diff = compare_metadata(MigrationContext.configure(conn), Base.metadata)
    assert diff == [], f"models and migrations disagree: {diff}"


def test_reopen_is_idempotent(db_url: str) -> None:
    a = Store(db_url)
    dev = a.upsert_device("SIM-1", "sim")
    a.close()
    b = Store(db_url)  # second migration run: nothing to do, data kept
    assert b.schema_revision() == HEAD
    assert b.get_device(dev)["unique_id"] == "SIM-1"
    b.close()


def test_device_upsert_keeps_identity_and_updates(store: Store) -> None:
    first = store.upsert_device("SIM-3", "sim", "DUT-1", "fw 1", "bench sim")
    again = store.upsert_device("SIM-3", "sim", "", "fw 2", "")
    other = store.upsert_device("SIM-4", "sim")
    assert first == again != other
    dev = store.get_device(first)
    assert dev["firmware"] == "fw 2"
    assert dev["serial"] == "DUT-1", "an empty value must not wipe a known serial"
    assert [d["unique_id"] for d in store.list_devices()] == ["SIM-3", "SIM-4"]
    with pytest.raises(StorageError):
        store.upsert_device("")


def test_session_lifecycle_and_param_writes(store: Store) -> None:
    dev = store.upsert_device("SIM-1", "sim")
    store.create_session(
        "s-1", dev, "ann", "bench-1", "sim:?seed=1", "default", "/data/r/s-1.imurec", serial="DUT-9"
    )
    row = store.get_session("s-1")
    assert row["state"] == "connecting" and row["operator"] == "ann" and row["serial"] == "DUT-9"
    store.update_session("s-1", state="review")
    err = {"code": "write_refused", "message": "refused", "hint": "h"}
    store.update_session("s-1", state="failed", error=err)
    row = store.get_session("s-1")
    assert row["state"] == "failed" and row["error"] == err
    assert row["updated_at"] >= row["created_at"]
    with pytest.raises(StorageError, match="no session"):
        store.update_session("s-missing", state="done")
    with pytest.raises(StorageError, match="no field"):
        store.update_session("s-1", colour="red")

    store.record_param_write("s-1", "ACC_OFF_X", 0.0, 0.12, 0.12, True)
    store.record_param_write("s-1", "ACC_OFF_Y", 0.0, 0.5, 0.4, False)
    store.record_param_write("s-1", "ACC_OFF_X", 0.12, 0.0, 0.0, True, kind="rollback")
    writes = store.list_param_writes("s-1")
    assert [(w["name"], w["kind"], w["ok"]) for w in writes] == [
        ("ACC_OFF_X", "write", True),
        ("ACC_OFF_Y", "write", False),
        ("ACC_OFF_X", "rollback", True),
    ]
    assert writes[1]["read_back"] == pytest.approx(0.4)
    with pytest.raises(StorageError):
        store.record_param_write("s-1", "X", 1, 2, 2, True, kind="guess")
    with pytest.raises(StorageError):
        store.record_param_write("s-unknown", "X", 1, 2, 2, True)  # foreign key


def test_calibrations_round_trip_and_filter(store: Store) -> None:
    dev = store.upsert_device("SIM-1", "sim")
    store.create_session("s-1", dev, station_id="b")
    store.create_session("s-2", dev, station_id="b")
    rec = make_record(3)
    rec["odd"] = float("nan")
    c1 = store.save_calibration("s-1", "DUT-1", {**rec, "review": {"pass": True}})
    c2 = store.save_calibration("s-2", "DUT-2", rec, passed=False)
    got = store.get_calibration(c1)
    assert got["record"]["accelerometer"]["scale"] == pytest.approx(rec["accelerometer"]["scale"])
    assert got["record"]["odd"] is None, "NaN is stored as null, never as invalid JSON"
    assert got["pass"] is True and got["device_id"] == dev and got["session"] == "s-1"
    assert [c["id"] for c in store.list_calibrations()] == [c2, c1]
    assert [c["id"] for c in store.list_calibrations("DUT-1")] == [c1]
    assert store.list_calibrations(session_id="s-2")[0]["pass"] is False
    assert "record" not in store.list_calibrations()[0]
    assert store.get_calibration(9999) is None
    with pytest.raises(StorageError):
        store.save_calibration("s-nope", "x", rec)


def test_mark_interrupted_only_live_sessions(store: Store) -> None:
    for sid, state in [("a", "collecting"), ("b", "done"), ("c", "writing"), ("d", "cancelled")]:
        store.create_session(sid, None, station_id="bench-1", state=state)
    store.create_session("e", None, station_id="other", state="warmup")
    assert sorted(store.mark_interrupted(station_id="bench-1")) == ["a", "c"]
    assert store.get_session("a")["state"] == "failed"
    assert store.get_session("a")["error"]["code"] == INTERRUPTED_ERROR["code"]
    assert store.get_session("b")["state"] == "done"
    assert store.get_session("e")["state"] == "warmup", (
        "another station's live session is left alone"
    )
    assert store.mark_interrupted() == ["e"]
    assert store.mark_interrupted() == []


def test_threads_write_concurrently(store: Store) -> None:
    """Eight session threads writing at once: every row lands, no error."""
    dev = store.upsert_device("SIM-T", "sim")
    errors: list[BaseException] = []

    def worker(k: int) -> None:
        try:
            sid = f"t-{k}"
            store.create_session(sid, dev, station_id="b")
            for i in range(15):
                store.record_param_write(sid, f"P{i}", i, i + 1, i + 1, True)
                store.update_session(sid, state="writing")
            store.save_calibration(sid, f"DUT-{k}", {"schema": "x", "k": k})
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert len(store.list_calibrations()) == 8
    assert all(len(store.list_param_writes(f"t-{k}")) == 15 for k in range(8))


def test_sqlite_file_uses_wal(tmp_path: Path) -> None:
    store = Store(f"sqlite:///{tmp_path / 'sub' / 'st.db'}")
    with store.engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
    assert store.ping()
    store.close()


def test_bad_urls_are_typed_errors(tmp_path: Path) -> None:
    with pytest.raises(StorageError, match="bad database URL"):
        Store("not a url")
    with pytest.raises(StorageError, match="cannot open the database") as info:
        Store("postgresql+psycopg://nobody@127.0.0.1:1/none?connect_timeout=2")
    assert "STATION_DATABASE_URL" in (info.value.hint or "")


def test_outcome_starts_not_written_and_is_set_and_filtered(store: Store) -> None:
    dev = store.upsert_device("SIM-O", "sim")
    store.create_session("s-o", dev, station_id="bench-7")
    store.create_session("s-p", dev, station_id="bench-7")
    rec = {**make_record(5), "sensor": {"instance": 1, "device_id": 77, "kind": "accel"}}
    a = store.save_calibration("s-o", "DUT-O", {**rec, "product": "sim-imu"}, passed=True)
    b = store.save_calibration("s-o", "DUT-O", rec, passed=True)
    c = store.save_calibration("s-p", "DUT-P", rec, passed=False)
    row = store.get_calibration(a)
    assert row["outcome"] == "not_written", "a fit alone never reached the device"
    assert row["product"] == "sim-imu" and row["station_id"] == "bench-7" and row["imu"] == 1
    assert row["software_version"]
    assert store.set_session_outcome("s-o", "written") == 2
    store.set_outcome(a, "verified")
    store.set_outcome(c, "rolled_back")
    assert {r["id"]: r["outcome"] for r in store.list_calibrations()} == {
        a: "verified",
        b: "written",
        c: "rolled_back",
    }
    assert [r["id"] for r in store.list_calibrations(outcome="verified")] == [a]
    assert [r["id"] for r in store.list_calibrations(outcome="rolled_back")] == [c]
    assert store.list_calibrations(outcome="not_written") == []
    assert [r["id"] for r in store.list_calibrations(product="sim-imu")] == [a]
    assert len(store.list_calibrations(station_id="bench-7")) == 3
    with pytest.raises(StorageError, match="unknown calibration outcome"):
        store.set_outcome(a, "PASS")
    with pytest.raises(StorageError, match="no calibration"):
        store.set_outcome(99999, "verified")
    with pytest.raises(StorageError, match="unknown calibration outcome"):
        store.list_calibrations(outcome="maybe")
    assert set(OUTCOMES) == {"verified", "written", "rolled_back", "not_written"}


def test_values_columns_hold_the_record_numbers(store: Store) -> None:
    rec = make_record(8)
    cid = store.save_calibration(None, "DUT-V", rec)
    with store.engine.connect() as conn:
        row = conn.exec_driver_sql(
            f"SELECT {COLUMNS['accelerometer.scale.s_y']}, {COLUMNS['gyroscope.misalignment.g_yx']},"
            f" {COLUMNS['gyroscope.std.bias.b_z']}, {COLUMNS['accelerometer.residual_rms']}"
            f" FROM calibrations WHERE id = {cid}"
        ).one()
    assert row[0] == pytest.approx(rec["accelerometer"]["scale"][1])
    assert row[1] == pytest.approx(rec["gyroscope"]["misalignment"][5])
    assert row[2] == pytest.approx(rec["gyroscope"]["std"]["bias"][2])
    assert row[3] == pytest.approx(rec["accelerometer"]["residual_rms"])


def test_upgrade_from_0001_backfills(tmp_path: Path) -> None:
    """A database of revision 0001 with a stored calibration migrates to head: the
    row keeps its record, becomes not_written and gets its values and station."""
    from alembic import command
    from alembic.config import Config

    from station.storage.store import MIGRATIONS

    url = f"sqlite:///{tmp_path / 'old.db'}"
    old = Store(url, migrate=False)
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    with old.engine.begin() as conn:
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, "0001")
        conn.exec_driver_sql(
            "INSERT INTO sessions (id, state, operator, station_id, device_string, plan, serial,"
            " recording_path, created_at, updated_at) VALUES ('s-old', 'done', '', 'bench-old',"
            " '', '', 'DUT-OLD', '', '2026-01-01 00:00:00', '2026-01-01 00:00:00')"
        )
        import json

        conn.exec_driver_sql(
            "INSERT INTO calibrations (session_id, serial, passed, record, created_at)"
            " VALUES ('s-old', 'DUT-OLD', 1, ?, '2026-01-01 00:00:00')",
            (json.dumps(make_record(2)),),
        )
    old.close()
    new = Store(url)
    assert new.schema_revision() == HEAD
    (row,) = new.list_calibrations()
    assert row["outcome"] == "not_written" and row["station_id"] == "bench-old"
    with new.engine.connect() as conn:
        scale = conn.exec_driver_sql(
            f"SELECT {COLUMNS['accelerometer.scale.s_x']} FROM calibrations"
        ).scalar()
    assert scale == pytest.approx(make_record(2)["accelerometer"]["scale"][0])
    new.close()
