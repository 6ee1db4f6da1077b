"""The session recording format: round trip, torn tail, reopen and append, damage."""

from __future__ import annotations

import json
import struct
import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rec_helpers import make_samples

from station.recordings import (
    CorruptRecording,
    RecordingError,
    RecordingWriter,
    load_recording,
    read_imurec,
)
from station.recordings.imurec import MAGIC, ROW_BYTES


def _write(path, n=1000, temp=True, meta=None, chunks=7):
    t, a, g, tp = make_samples(n, temp=temp)
    with RecordingWriter(path, meta or {"device": "sim:?seed=3", "rate_hz": 100}) as w:
        for idx in np.array_split(np.arange(n), chunks):
            w.append(t[idx], a[idx], g[idx], None if tp is None else tp[idx])
    return t, a, g, tp


def test_round_trip_with_metadata(tmp_path):
    path = tmp_path / "s.imurec"
    t, a, g, tp = _write(path)
    rec = load_recording(path)
    np.testing.assert_array_equal(rec.t, t)
    np.testing.assert_array_equal(rec.accel, a)
    np.testing.assert_array_equal(rec.gyro, g)
    np.testing.assert_array_equal(rec.temp, tp)
    assert rec.metadata == {"device": "sim:?seed=3", "rate_hz": 100} and rec.format == "imurec"
    raw = path.read_bytes()
    assert raw.startswith(MAGIC)
    (length,) = struct.unpack("<I", raw[12:16])
    assert (16 + length) % 8 == 0 and len(raw) == 16 + length + 1000 * ROW_BYTES


def test_format_detected_by_content_not_extension(tmp_path):
    path = tmp_path / "session.bin"
    t, *_ = _write(path, temp=False)
    rec = load_recording(path)
    assert rec.format == "imurec" and rec.temp is None and len(rec) == len(t)


def test_torn_tail_ignored_on_read(tmp_path):
    path = tmp_path / "s.imurec"
    _, a, *_ = _write(path)
    with open(path, "ab") as fh:
        fh.write(b"\x01" * (ROW_BYTES // 2 + 3))  # a crash in the middle of a row
    rec = load_recording(path)
    assert len(rec) == 1000 and "torn last row" in rec.warnings[0]
    np.testing.assert_array_equal(rec.accel, a)


def test_zero_filled_tail_ignored(tmp_path):
    path = tmp_path / "s.imurec"
    _write(path)
    with open(path, "ab") as fh:
        fh.write(b"\x00" * (3 * ROW_BYTES))
    data = read_imurec(path)
    assert data.rows.shape == (1000, 8) and "zero-filled" in data.warnings[0]


def test_reopen_appends_after_cutting_a_torn_row(tmp_path):
    path = tmp_path / "s.imurec"
    t, a, g, tp = make_samples(600)
    with RecordingWriter(path, {"session": "s-1"}) as w:
        w.append(t[:400], a[:400], g[:400], tp[:400])
    with open(path, "ab") as fh:
        fh.write(b"\x07" * 10)
    with RecordingWriter(path, {"ignored": True}) as w:  # a restarted service resumes
        assert w.samples == 400 and w.metadata == {"session": "s-1"}
        w.append(t[400:], a[400:], g[400:], tp[400:])
    rec = load_recording(path)
    assert rec.warnings == [] and rec.metadata == {"session": "s-1"}
    np.testing.assert_array_equal(rec.t, t)
    np.testing.assert_array_equal(rec.gyro, g)


def test_flush_makes_rows_readable_while_writing(tmp_path):
    path = tmp_path / "s.imurec"
    t, a, g, _ = make_samples(300)
    w = RecordingWriter(path, {}, flush_interval_s=3600)
    w.append(t[:200], a[:200], g[:200])
    w.flush()
    assert len(read_imurec(path).rows) == 200  # what a crash now would keep
    w.append(t[200:], a[200:], g[200:])
    w.close()
    assert len(read_imurec(path).rows) == 300
    with pytest.raises(Exception, match="closed"):
        w.append(t[:1], a[:1], g[:1])


def test_append_from_threads_keeps_rows_whole(tmp_path):
    path = tmp_path / "s.imurec"
    w = RecordingWriter(path, {}, flush_interval_s=0.0, fsync=False)
    t, a, g, _ = make_samples(4000)

    def worker(k):
        for i in range(k * 1000, (k + 1) * 1000, 10):
            w.append(t[i : i + 10], a[i : i + 10], g[i : i + 10])

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    w.close()
    rows = read_imurec(path).rows
    order = np.argsort(rows[:, 0])
    np.testing.assert_array_equal(rows[order, 0], t)
    np.testing.assert_array_equal(rows[order, 1:4], a)


@pytest.mark.parametrize("damage", ["magic", "truncated_header", "version", "json", "columns"])
def test_damaged_header_refused(tmp_path, damage):
    path = tmp_path / "s.imurec"
    _write(path, n=20)
    raw = bytearray(path.read_bytes())
    (length,) = struct.unpack("<I", raw[12:16])
    if damage == "magic":
        raw[1:7] = b"IMUXXX"
        path = tmp_path / "s2.imurec"
    elif damage == "truncated_header":
        raw = raw[:20]
    elif damage == "version":
        raw[8:12] = struct.pack("<I", 99)
    elif damage == "json":
        raw[16:18] = b"{{"
    else:
        header = json.loads(raw[16 : 16 + length])
        header["columns"] = ["t", "x"]
        text = json.dumps(header).encode().ljust(length)
        raw[16 : 16 + length] = text[:length]
    path.write_bytes(bytes(raw))
    with pytest.raises(CorruptRecording) as info:
        load_recording(path)
    assert "\n" not in str(info.value)


def test_metadata_must_be_json(tmp_path):
    with pytest.raises(Exception, match="JSON"):
        RecordingWriter(tmp_path / "m.imurec", {"bad": object()})


@settings(max_examples=30, deadline=None)
@given(
    sizes=st.lists(st.integers(0, 50), min_size=1, max_size=8), tear=st.integers(0, ROW_BYTES - 1)
)
def test_property_batches_round_trip_and_tear(tmp_path_factory, sizes, tear):
    """Any batch sizes read back in order; any torn tail loses only the partial row."""
    path = tmp_path_factory.mktemp("p") / "p.imurec"
    n = sum(sizes)
    rng = np.random.default_rng(n)
    t = np.arange(n) * 0.01
    a, g = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    with RecordingWriter(path, {"n": n}) as w:
        start = 0
        for k in sizes:
            w.append(t[start : start + k], a[start : start + k], g[start : start + k])
            start += k
    with open(path, "ab") as fh:
        fh.write(b"\x05" * tear)
    data = read_imurec(path)
    np.testing.assert_array_equal(data.rows[:, 0], t)
    np.testing.assert_array_equal(data.rows[:, 4:7], g)
    assert np.isnan(data.rows[:, 7]).all()
    assert bool(data.warnings) == (tear > 0)


@settings(max_examples=60, deadline=None)
@given(tail=st.binary(max_size=300), cut=st.integers(0, 40))
def test_property_damaged_file_gives_a_typed_error(tmp_path_factory, tail, cut):
    """Random rows after a valid start, or a file cut short anywhere: a typed error at worst."""
    path = tmp_path_factory.mktemp("d") / "d.imurec"
    _write(path, n=30, chunks=2)
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) - cut * 37] + tail if cut < 30 else raw[: cut * 3])
    try:
        rec = load_recording(path)
    except RecordingError as exc:
        assert "\n" not in str(exc)
        return
    assert np.all(np.diff(rec.t) > 0) and np.isfinite(rec.accel).all()
