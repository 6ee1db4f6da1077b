"""CSV reading and writing: any column order, optional temp, clear errors with line numbers."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from rec_helpers import make_samples

from station.recordings import (
    ColumnError,
    NonNumericCell,
    RecordingError,
    TimeUnitError,
    TooShort,
    UnknownFormat,
    load_recording,
    read_csv,
    write_csv,
)
from station.recordings.csvfile import CsvWriter, format_rows


def _write_cols(path, names, cols, newline="\n", header_extra=""):
    lines = [header_extra + ",".join(names)]
    for row in np.column_stack(cols):
        lines.append(",".join(repr(float(v)) for v in row))
    path.write_text(newline.join(lines) + newline)


def test_any_column_order_and_extra_columns(tmp_path, samples):
    t, accel, gyro, temp = samples
    names = ["gz", "temp", "ax", "t", "extra", "gy", "ay", "gx", "az"]
    cols = {
        "t": t,
        "ax": accel[:, 0],
        "ay": accel[:, 1],
        "az": accel[:, 2],
        "gx": gyro[:, 0],
        "gy": gyro[:, 1],
        "gz": gyro[:, 2],
        "temp": temp,
        "extra": -t,
    }
    path = tmp_path / "r.csv"
    _write_cols(path, names, [cols[n] for n in names])
    rec = load_recording(path)
    np.testing.assert_array_equal(rec.t, t)
    np.testing.assert_array_equal(rec.accel, accel)
    np.testing.assert_array_equal(rec.gyro, gyro)
    np.testing.assert_array_equal(rec.temp, temp)
    assert rec.format == "csv" and rec.warnings == []


def test_temp_optional_crlf_comments_aliases_blank_lines(tmp_path, samples):
    t, accel, gyro, _ = samples
    path = tmp_path / "r.csv"
    _write_cols(
        path,
        [" Time ", "AX", "ay", "az", "gx", "gy", '"gz"'],
        [t, *accel.T, *gyro.T],
        newline="\r\n",
        header_extra="# logger v2\r\n\r\n",
    )
    path.write_bytes(path.read_bytes() + b"\r\n\r\n")
    table = read_csv(path)
    assert table.temp is None and table.comments == ["logger v2"] and table.first_line == 4
    np.testing.assert_array_equal(table.t, t)
    np.testing.assert_array_equal(table.gyro, gyro)


def test_writer_round_trip_exact(tmp_path, samples):
    t, accel, gyro, temp = samples
    path = tmp_path / "w.csv"
    with CsvWriter(path) as w:  # temp decided on first append
        w.append(t[:100], accel[:100], gyro[:100], temp[:100])
        w.append(t[100:], accel[100:], gyro[100:], temp[100:])
    assert path.read_text().splitlines()[0] == "t,ax,ay,az,gx,gy,gz,temp"
    rec = load_recording(path)
    np.testing.assert_array_equal(rec.accel, accel)
    np.testing.assert_array_equal(rec.temp, temp)


any_float = st.floats(width=64)  # NaN and ±inf too: the reader returns them, validation drops them


@settings(max_examples=40, deadline=None)
@given(
    values=arrays(np.float64, st.tuples(st.integers(1, 40), st.just(6)), elements=any_float),
    start=st.floats(-1e6, 1e6),
    temp=st.booleans(),
)
def test_property_format_parse_round_trip(tmp_path_factory, values, start, temp):
    """Any float64 written by the writer reads back bit-identical (through the bulk parser)."""
    n = values.shape[0]
    t = start + np.arange(n, dtype=np.float64)
    tmp = values[:, 0] if temp else None
    path = tmp_path_factory.mktemp("rt") / "p.csv"
    write_csv(path, t, values[:, :3], values[:, 3:], tmp)
    table = read_csv(path)
    np.testing.assert_array_equal(table.accel, values[:, :3])
    np.testing.assert_array_equal(table.gyro, values[:, 3:])
    np.testing.assert_array_equal(table.t, t)
    if temp:
        np.testing.assert_array_equal(table.temp, tmp)


def test_format_rows_large_blocks():
    n = 70_000  # more than one formatting block
    col = np.arange(n) * 0.5
    text = format_rows([col, -col])
    lines = text.splitlines()
    assert len(lines) == n and lines[-1] == f"{(n - 1) * 0.5!r},{-(n - 1) * 0.5!r}"


def test_bulk_parse_chunks(tmp_path, monkeypatch):
    """Chunk boundaries never split or lose a row."""
    import station.recordings.textparse as tp

    monkeypatch.setattr(tp, "CHUNK_BYTES", 1000)
    t, accel, gyro, temp = make_samples(n=2000)
    path = tmp_path / "c.csv"
    write_csv(path, t, accel, gyro, temp)
    table = read_csv(path)
    np.testing.assert_array_equal(table.accel, accel)
    # and a bad cell far into the file is located exactly
    lines = path.read_text().splitlines()
    lines[1500] = lines[1500].replace(",", ",x", 1)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(NonNumericCell, match=r"line 1501, column ax: 'x"):
        read_csv(path)


@pytest.mark.parametrize(
    ("text", "error", "pattern"),
    [
        ("t,ax,ay,az,gx,gy\n0,1,2,3,4,5\n", ColumnError, r"lacks column\(s\) gz"),
        ("t,ax,ay,az,gx,gy,gz,ax\n0,1,2,3,4,5,6,7\n", ColumnError, "more than once"),
        ("0,1,2,3,4,5,6\n1,1,2,3,4,5,6\n", ColumnError, "no header row"),
        ("t;ax;ay;az;gx;gy;gz\n0;1,5;2;3;4;5;6\n", NonNumericCell, "line 2"),  # decimal comma
        (
            "t,ax,ay,az,gx,gy,gz\n0,1,2,3,4,5,6\n0.1,1,2,3,4,5\n0.2,1,2,3,4,5,6\n",
            ColumnError,
            "line 3 has 6 fields",
        ),
        (
            "t,ax,ay,az,gx,gy,gz\n0,1,2,3,4,5,6\n0.1,1,2,abc,4,5,6\n",
            NonNumericCell,
            "line 3, column az: 'abc' is not a number",
        ),
        (
            "t,ax,ay,az,gx,gy,gz\n0,1,2,3,4,5,6\n0.1,1,,3,4,5,6\n",
            NonNumericCell,
            "line 3, column ay: empty cell",
        ),
        ("t,ax,ay,az,gx,gy,gz\n", TooShort, "no data rows"),
        ("", TooShort, "empty"),
    ],
)
def test_bad_csv(tmp_path, text, error, pattern):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(error, match=pattern) as info:
        load_recording(path)
    assert "\n" not in str(info.value)


def test_binary_file_is_unknown_format(tmp_path):
    path = tmp_path / "x.bin"
    path.write_bytes(b"\x00\x01\x02" * 100)
    with pytest.raises(UnknownFormat):
        load_recording(path)


def test_byte_order_mark_and_time_unit(tmp_path, samples):
    t, accel, gyro, _ = samples
    path = tmp_path / "ms.csv"
    write_csv(path, t * 1000.0, accel, gyro)  # a logger stamping milliseconds
    path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())
    with pytest.raises(TimeUnitError, match=r"sample step is 10 s .* milliseconds"):
        load_recording(path)
    rec = load_recording(path, time_unit="ms")
    np.testing.assert_allclose(rec.t, t)
    assert rec.rate_hz == pytest.approx(100.0)


def test_torn_last_line_dropped_with_warning(tmp_path, samples):
    t, accel, gyro, temp = samples
    path = tmp_path / "torn.csv"
    write_csv(path, t, accel, gyro, temp)
    text = path.read_text()
    path.write_text(text[: text.rindex("\n", 0, len(text) - 1) + 12])  # crash mid-line
    rec = load_recording(path)
    assert len(rec) == len(t) - 1 and "incomplete last line 501" in rec.warnings[0]
    np.testing.assert_array_equal(rec.accel, accel[:-1])
    # a short line that is not the last one is still an error
    lines = text.splitlines()
    lines[10] = lines[10][:12]
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ColumnError, match="line 11 has"):
        load_recording(path)


def test_read_progress_reaches_one(tmp_path, monkeypatch):
    import station.recordings.textparse as tp

    monkeypatch.setattr(tp, "CHUNK_BYTES", 2000)
    t, accel, gyro, temp = make_samples(n=1500)
    path = tmp_path / "p.csv"
    write_csv(path, t, accel, gyro, temp)
    seen = []
    rec = load_recording(path, progress=lambda stage, f: seen.append((stage, f)))
    assert len(rec) == 1500 and len(seen) > 10
    assert {s for s, _ in seen} == {"read"} and seen[-1][1] == 1.0
    assert all(0 < f <= 1 for _, f in seen)


@settings(max_examples=150, deadline=None)
@given(
    header=st.sampled_from(["t,ax,ay,az,gx,gy,gz\n", "t,ax,ay,az,gx,gy,gz,temp\n", "", "# c\n"]),
    body=st.text(alphabet="0123456789.,-+e\n\r naib#\t", max_size=400),
)
def test_property_garbage_gives_a_typed_error(tmp_path_factory, header, body):
    """Whatever the bytes, the reader returns a recording or raises a RecordingError."""
    path = tmp_path_factory.mktemp("g") / "g.csv"
    path.write_text(header + body)
    try:
        rec = load_recording(path)
    except RecordingError as exc:
        assert "\n" not in str(exc)
        return
    assert rec.accel.shape == (len(rec.t), 3) and np.all(np.diff(rec.t) > 0)
