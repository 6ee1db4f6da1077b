"""``station simulate recording``: files in every format, truth consistent with the data."""

from __future__ import annotations

import json

import numpy as np
import pytest

from drivers.simulated.physics import ImuIntrinsics
from station.cli import main
from station.recordings import load_recording


def _sim(tmp_path, capsys, *extra, name="rec.csv"):
    out, truth = tmp_path / name, tmp_path / "truth.json"
    rc = main(
        [
            "simulate",
            "recording",
            "--seed",
            "5",
            "--poses",
            "6",
            "--init-s",
            "5",
            "--output",
            str(out),
            "--truth",
            str(truth),
            *extra,
        ]
    )
    assert rc == 0
    assert "wrote" in capsys.readouterr().out
    return out, json.loads(truth.read_text())


def _check_static_norm(rec, truth):
    """During the initial hold the true model maps raw readings to |a| = g."""
    intr = ImuIntrinsics.from_json(truth)
    still = rec.t < truth["holds_s"][0][1] - 0.5
    acc_true, gyro_true = intr.true_from_raw(rec.accel[still], rec.gyro[still])
    noise = truth["config"]["acc_noise"]
    assert np.linalg.norm(acc_true, axis=1).mean() == pytest.approx(truth["gravity"], abs=5 * noise)
    assert np.abs(gyro_true.mean(axis=0)).max() < 3 * truth["config"]["gyro_noise"]


@pytest.mark.parametrize("units", ["si", "g", "counts"])
def test_csv_in_each_unit(tmp_path, capsys, units):
    out, truth = _sim(tmp_path, capsys, "--units", units)
    rec = load_recording(out)
    assert out.read_text().splitlines()[0] == "t,ax,ay,az,gx,gy,gz,temp"
    assert rec.warnings == [] and rec.rate_hz == pytest.approx(100.0)
    assert truth["schema"] == "station.simulation-truth/1" and len(truth["poses"]) == 7
    assert truth["recording"]["samples"] == len(rec)
    _check_static_norm(rec, truth)


def test_imutk_pair_and_imurec_hold_the_same_samples(tmp_path, capsys):
    csv, _ = _sim(tmp_path, capsys, "--no-temp", name="a.csv")
    acc, truth = _sim(tmp_path, capsys, "--format", "imutk", name="sim_acc.txt")
    gyro = tmp_path / "sim_gyro.txt"
    assert truth["recording"]["files"] == [str(acc), str(gyro)]
    rec_b, _ = _sim(tmp_path, capsys, "--format", "imurec", name="s.imurec")
    a, b, c = load_recording(csv), load_recording((acc, gyro)), load_recording(rec_b)
    assert a.temp is None
    for other in (b, c):
        np.testing.assert_array_equal(a.t, other.t)
        np.testing.assert_array_equal(a.accel, other.accel)
        np.testing.assert_array_equal(a.gyro, other.gyro)
    assert c.metadata["seed"] == 5


def test_quirks_are_repaired_on_read(tmp_path, capsys):
    clean, _ = _sim(tmp_path, capsys, "--rate", "200", name="clean.csv")
    quant, truth = _sim(tmp_path, capsys, "--rate", "200", "--clock-tick", "0.01", name="q.csv")
    a, q = load_recording(clean), load_recording(quant)
    assert truth["recording"]["clock_tick_s"] == 0.01
    assert "re-timed" in q.warnings[0] and len(q) == len(a)
    assert np.abs(q.t - a.t).max() < 0.01
    dropped, truth = _sim(tmp_path, capsys, "--drop", "4", name="d.csv")
    d = load_recording(dropped)
    assert len(truth["recording"]["dropped_indices"]) == 4
    assert d.report["bridged_samples"] == 4 and "bridged 4 gap(s)" in d.warnings[0]


def test_rounded_counts_are_integers(tmp_path, capsys):
    out, _ = _sim(tmp_path, capsys, "--units", "counts", "--round")
    rec = load_recording(out)
    np.testing.assert_array_equal(rec.accel, np.rint(rec.accel))
    assert 20000 < rec.accel.mean() < 45000


def test_bad_options_one_line(tmp_path, capsys):
    rc = main(
        [
            "simulate",
            "recording",
            "--output",
            str(tmp_path / "x.csv"),
            "--bumps",
            "50",
            "--poses",
            "4",
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "--bumps 50" in err
    rc = main(["simulate", "recording", "--output", str(tmp_path / "no" / "x.csv")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "cannot write" in err


def test_format_follows_the_extension_and_content_wins_on_read(tmp_path, capsys):
    out, _ = _sim(tmp_path, capsys, name="s.imurec")
    assert out.read_bytes().startswith(b"\x89IMUREC\n")
    csv_named_imurec, _ = _sim(tmp_path, capsys, "--format", "csv", name="c.imurec")
    a, b = load_recording(out), load_recording(csv_named_imurec)
    assert (a.format, b.format) == ("imurec", "csv")
    np.testing.assert_array_equal(a.accel, b.accel)
