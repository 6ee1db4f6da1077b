"""``station calibrate`` on bad input: one line on stderr, non-zero exit, never a traceback."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from station.cli import main
from station.recordings import write_csv
from station.recordings.imutk import write_imutk_pair

HEADER = "t,ax,ay,az,gx,gy,gz"


def _engine_ready() -> bool:
    try:
        from station.calibration import calibrate  # noqa: F401
    except ImportError:
        return False
    return True


needs_engine = pytest.mark.skipif(not _engine_ready(), reason="calibration engine not built yet")


def _fails(capsys, argv, pattern):
    rc = main(["calibrate", *argv])
    err = capsys.readouterr().err
    assert rc != 0, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("station calibrate: error: "), lines[0]
    assert pattern in lines[0], lines[0]
    return lines[0]


def _samples(n=2000, rate=100.0):
    rng = np.random.default_rng(0)
    t = np.arange(n) / rate
    return t, rng.normal(0, 0.01, (n, 3)) + np.array([0, 0, 9.8]), rng.normal(0, 0.001, (n, 3))


def _csv(tmp_path, text, name="r.csv"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def test_missing_file(capsys, tmp_path):
    _fails(capsys, [str(tmp_path / "nope.csv")], "no such file")


def test_folder_instead_of_file(capsys, tmp_path):
    _fails(capsys, [str(tmp_path)], "is a folder")


def test_missing_columns(capsys, tmp_path):
    path = _csv(tmp_path, "t,ax,ay,az,gx,gy\n0,1,2,3,4,5\n")
    _fails(capsys, [path], "lacks column(s) gz")


def test_wrong_field_count(capsys, tmp_path):
    path = _csv(tmp_path, f"{HEADER}\n0,1,2,3,4,5,6\n0.01,1,2,3,4,5,6,7\n")
    _fails(capsys, [path], "line 3 has 8 fields, expected 7")


def test_non_numeric_cell(capsys, tmp_path):
    path = _csv(tmp_path, f"{HEADER}\n0,1,2,3,4,5,6\n0.01,1,2,3,4,five,6\n")
    _fails(capsys, [path], "line 3, column gy: 'five' is not a number")


def test_binary_and_empty_files(capsys, tmp_path):
    b = tmp_path / "x.dat"
    b.write_bytes(bytes(range(256)) * 4)
    _fails(capsys, [str(b)], "binary file")
    _fails(capsys, [_csv(tmp_path, "", "e.csv")], "is empty")


def test_non_monotonic_timestamps(capsys, tmp_path):
    t, a, g = _samples()
    t = t.copy()
    t[1234] = t[1200]
    write_csv(tmp_path / "r.csv", t, a, g)
    _fails(capsys, [str(tmp_path / "r.csv")], "timestamps go backwards at line 1236")


def test_irregular_timestamps(capsys, tmp_path):
    _, a, g = _samples()
    t = np.cumsum(np.random.default_rng(3).uniform(0.001, 0.04, a.shape[0]))
    write_csv(tmp_path / "r.csv", t, a, g)
    _fails(capsys, [str(tmp_path / "r.csv")], "irregular timestamps")


def test_many_nan_rows(capsys, tmp_path):
    t, a, g = _samples()
    a = a.copy()
    a[::10, 2] = np.nan
    g[5::10, 0] = np.inf
    write_csv(tmp_path / "r.csv", t, a, g)
    _fails(capsys, [str(tmp_path / "r.csv")], "400 of 2000 rows (20.0%) hold NaN or infinite")


def test_long_gap(capsys, tmp_path):
    t, a, g = _samples()
    keep = np.ones(t.shape[0], bool)
    keep[500:900] = False
    write_csv(tmp_path / "r.csv", t[keep], a[keep], g[keep])
    _fails(capsys, [str(tmp_path / "r.csv")], "a gap of 4.01 s (400 missing samples)")


def test_mismatched_pair(capsys, tmp_path):
    t, a, g = _samples()
    write_imutk_pair(tmp_path / "a.txt", tmp_path / "g1.txt", t, a, g)
    write_imutk_pair(tmp_path / "a2.txt", tmp_path / "g.txt", t[:900] + 0.3, a[:900], g[:900])
    _fails(capsys, [str(tmp_path / "a.txt"), str(tmp_path / "g.txt")], "the files do not match")


@pytest.mark.parametrize(
    ("args", "pattern"),
    [
        (["--gravity", "1.0"], "--gravity 1 is not a local gravity"),
        (["--gravity", "nan"], "is not a local gravity"),
        (["--init-s", "-3"], "--init-s -3 must be a positive"),
        (["--init-s", "500"], "--init-s 500 s is not shorter than the recording"),
        (["--output", "/nonexistent-folder/x.json"], "folder /nonexistent-folder does not exist"),
        (["--max-invalid", "2"], "--max-invalid 2 must be a share"),
        (["--output", "{rec}"], "would overwrite the recording"),
    ],
)
def test_bad_options(capsys, tmp_path, args, pattern):
    t, a, g = _samples()
    write_csv(tmp_path / "r.csv", t, a, g)
    args = [a.replace("{rec}", str(tmp_path / "r.csv")) for a in args]
    _fails(capsys, [str(tmp_path / "r.csv"), *args], pattern)


def test_bad_station_gravity_env(capsys, tmp_path, monkeypatch):
    t, a, g = _samples()
    write_csv(tmp_path / "r.csv", t, a, g)
    monkeypatch.setenv("STATION_GRAVITY", "9,81")
    _fails(capsys, [str(tmp_path / "r.csv")], "STATION_GRAVITY='9,81' is not a number")


@needs_engine
def test_no_motion(capsys, tmp_path):
    t, a, g = _samples(6000)  # 60 s still, nothing else
    write_csv(tmp_path / "still.csv", t, a, g)
    _fails(capsys, [str(tmp_path / "still.csv")], "")


@needs_engine
def test_too_few_poses(capsys, tmp_path):
    assert (
        main(
            [
                "simulate",
                "recording",
                "--seed",
                "4",
                "--poses",
                "3",
                "--output",
                str(tmp_path / "few.csv"),
            ]
        )
        == 0
    )
    capsys.readouterr()
    line = _fails(capsys, [str(tmp_path / "few.csv")], "")
    assert "pose" in line or "interval" in line


def test_real_process_prints_one_line(tmp_path):
    """Through the installed entry point: exit status and stderr of a real process."""
    path = _csv(tmp_path, "t,ax,ay\n0,1,2\n")
    proc = subprocess.run(
        [sys.executable, "-m", "station", "calibrate", path],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert proc.stderr.startswith("station calibrate: error: r.csv lacks column(s) az, gx, gy, gz")
    assert proc.stdout == ""


def test_timestamps_in_milliseconds(capsys, tmp_path):
    t, a, g = _samples()
    write_csv(tmp_path / "r.csv", t * 1000, a, g)
    _fails(capsys, [str(tmp_path / "r.csv")], "are the timestamps in milliseconds")
