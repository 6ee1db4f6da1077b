"""Exports parsed back the way the tools reading them do."""

from __future__ import annotations

import json

import numpy as np
import pytest
from service_fakes import make_record

from station.exports import ExportError, export_calibration, parse_imutk


def _stored(record: dict, **extra) -> dict:
    return {
        "id": 7,
        "serial": "DUT 1/../x",
        "created_at": "2026-01-01T00:00:00+00:00",
        "session": "s-1",
        "record": record,
        **extra,
    }


def _mission_planner(text: str) -> dict[str, float]:
    """As Mission Planner loads a .parm: '#' lines skipped, NAME,VALUE (or NAME VALUE)."""
    out = {}
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        name, value = [p for p in line.replace(",", " ").split() if p][:2]
        out[name] = float(value)
    return out


def _mavproxy(text: str) -> dict[str, float]:
    """As MAVProxy's `param load`: whitespace split, name then value."""
    out = {}
    for line in text.splitlines():
        if line.startswith("#") or not line.strip():
            continue
        assert "," not in line
        name, value = line.split()[:2]
        assert line[:16].rstrip() == name and line[16] == " ", "name padded to 16 columns"
        out[name] = float(value)
    return out


def _qgc(text: str) -> dict[str, tuple[int, int, float, int]]:
    out = {}
    lines = text.splitlines()
    assert "# Vehicle-Id Component-Id Name Value Type" in lines
    for line in lines:
        if line.startswith("#"):
            continue
        vid, cid, name, value, typ = line.split("\t")
        out[name] = (int(vid), int(cid), float(value), int(typ))
    return out


def test_json_is_the_record() -> None:
    rec = make_record(1)
    out = export_calibration(_stored(rec), "json")
    assert out.media_type == "application/json"
    assert json.loads(out.content) == rec
    assert out.filename == "DUT_1_.._x-7.json", "no path separators from the serial"


@pytest.mark.parametrize("fmt", ["ardupilot", "ardupilot-mavproxy"])
def test_ardupilot_from_full_model(fmt: str) -> None:
    rec = make_record(2)
    out = export_calibration(_stored(rec), fmt)
    assert out.filename.endswith(".parm")
    params = _mission_planner(out.content) if fmt == "ardupilot" else _mavproxy(out.content)
    for i, axis in enumerate("XYZ"):
        assert params[f"INS_ACCOFFS_{axis}"] == pytest.approx(
            -rec["accelerometer"]["bias"][i], rel=1e-8
        )
        assert params[f"INS_ACCSCAL_{axis}"] == pytest.approx(
            rec["accelerometer"]["scale"][i], rel=1e-8
        )
        assert params[f"INS_GYROFFS_{axis}"] == pytest.approx(
            rec["gyroscope"]["offset"][i], rel=1e-8
        )
    assert len(params) == 9
    assert "no misalignment" in out.content, "the file says what was dropped"
    second = _mission_planner(export_calibration(_stored(rec), "ardupilot", imu=2).content)
    assert set(second) == {
        f"INS_{p}_{a}" for p in ("ACC2OFFS", "ACC2SCAL", "GYR2OFFS") for a in "XYZ"
    }


def test_ardupilot_uses_the_fitted_stored_params_when_present() -> None:
    rec = make_record(2)
    rec["params"] = {"INS_ACCOFFS_X": 0.125, "INS_ACCSCAL_X": 1.01, "INS_GYROFFS_X": -0.003}
    params = _mission_planner(export_calibration(_stored(rec), "ardupilot").content)
    assert params == {"INS_ACCOFFS_X": 0.125, "INS_ACCSCAL_X": 1.01, "INS_GYROFFS_X": -0.003}


def test_ardupilot_out_of_range_is_flagged() -> None:
    rec = make_record(2)
    rec["accelerometer"]["bias"][0] = 5.0
    rec["accelerometer"]["offset"][0] = -5.0
    assert "WARNING: INS_ACCOFFS_X" in export_calibration(_stored(rec), "ardupilot").content


def test_px4_params() -> None:
    rec = make_record(4)
    out = export_calibration(_stored(rec), "px4")
    assert out.filename.endswith(".params")
    rows = _qgc(out.content)
    for i, axis in enumerate("XYZ"):
        assert rows[f"CAL_ACC0_{axis}OFF"][2] == pytest.approx(
            rec["accelerometer"]["offset"][i], rel=1e-8
        )
        assert rows[f"CAL_ACC0_{axis}SCALE"][2] == pytest.approx(
            rec["accelerometer"]["scale"][i], rel=1e-8
        )
        assert rows[f"CAL_GYRO0_{axis}OFF"][2] == pytest.approx(
            rec["gyroscope"]["offset"][i], rel=1e-8
        )
    assert {r[3] for r in rows.values()} == {9} and {r[:2] for r in rows.values()} == {(1, 1)}
    assert "CAL_ACC1_XOFF" in _qgc(export_calibration(_stored(rec), "px4", imu=2).content)


@pytest.mark.parametrize("units", ["si", "counts"])
@pytest.mark.parametrize("sensor", ["accelerometer", "gyroscope"])
def test_imutk_round_trip(units: str, sensor: str) -> None:
    """imu_tk's convention X' = T K (X − B) gives the record's body values."""
    rec = make_record(5, units=units)
    out = export_calibration(_stored(rec), "imutk", sensor=sensor)
    assert out.filename.endswith(("-acc.calib", "-gyro.calib"))
    t, k, b = parse_imutk(out.content)
    assert np.allclose(np.diag(t), 1) and np.count_nonzero(k - np.diag(np.diag(k))) == 0
    raw = np.random.default_rng(0).normal(size=(50, 3)) * (400 if units == "counts" else 1) - (
        32768 if units == "counts" else 0
    )
    imutk_body = (t @ k @ (raw - b).T).T
    matrix, offset = np.array(rec[sensor]["matrix"]), np.array(rec[sensor]["offset"])
    ours = (matrix @ (raw - offset).T).T
    assert np.allclose(imutk_body, ours, rtol=1e-8, atol=1e-9 * np.abs(ours).max())
    assert np.allclose(b, -np.array(rec[sensor]["bias"]))


def test_counts_record_refuses_flight_controller_formats() -> None:
    rec = make_record(6, units="counts")
    for fmt in ("ardupilot", "px4"):
        with pytest.raises(ExportError, match="m/s²") as info:
            export_calibration(_stored(rec), fmt)
        assert "json or imutk" in info.value.hint


def test_inconsistent_or_incomplete_records_are_refused() -> None:
    rec = make_record(7)
    rec["accelerometer"]["matrix"][0][1] += 0.05
    with pytest.raises(ExportError, match="not T·K"):
        export_calibration(_stored(rec), "imutk")
    rec = make_record(7)
    del rec["gyroscope"]["scale"]
    with pytest.raises(ExportError, match=r"gyroscope\.scale"):
        export_calibration(_stored(rec), "imutk", sensor="gyroscope")
    with pytest.raises(ExportError, match="unknown export format"):
        export_calibration(_stored(make_record(1)), "csv")
    with pytest.raises(ExportError, match="IMUs 1 to 3"):
        export_calibration(_stored(make_record(1)), "ardupilot", imu=4)


def test_flight_controller_formats_prefer_the_stored_model_fit() -> None:
    rec = make_record(8)
    restricted = make_record(9)
    for sensor in ("accelerometer", "gyroscope"):  # a scale/bias-only fit: no misalignment
        part = restricted[sensor]
        part["misalignment"] = [0.0] * len(part["misalignment"])
        part["matrix"] = np.diag(part["scale"]).tolist()
    rec["target"] = {
        "convention": "station",
        "accel_model": "scale_bias",
        "gyro_model": "bias",
        "stored_model": {k: restricted[k] for k in ("accelerometer", "gyroscope")},
    }
    rows = _qgc(export_calibration(_stored(rec), "px4").content)
    assert rows["CAL_ACC0_YSCALE"][2] == pytest.approx(
        restricted["accelerometer"]["scale"][1], rel=1e-8
    )
    assert rows["CAL_GYRO0_ZOFF"][2] == pytest.approx(
        restricted["gyroscope"]["offset"][2], rel=1e-8
    )
    text = export_calibration(_stored(rec), "ardupilot").content
    assert "model the firmware stores" in text
    assert _mission_planner(text)["INS_ACCOFFS_X"] == pytest.approx(
        restricted["accelerometer"]["offset"][0], rel=1e-8
    )


def test_flight_controller_formats_say_when_the_values_are_the_projection() -> None:
    rec = make_record(8)
    projected = {k: dict(rec[k]) for k in ("accelerometer", "gyroscope")}
    for part in projected.values():  # the full fit's offsets and scales, no misalignment
        part["misalignment"] = [0.0] * len(part["misalignment"])
        part["matrix"] = np.diag(part["scale"]).tolist()
    rec["target"] = {
        "convention": "ardupilot",
        "accel_model": "scale_bias",
        "gyro_model": "bias",
        "stored_values": {"policy": "projection", "accelerometer": "projection"},
        "stored_model": projected,
    }
    text = export_calibration(_stored(rec), "ardupilot").content
    assert "misalignment left uncorrected" in text
    assert _mission_planner(text)["INS_ACCOFFS_Y"] == pytest.approx(
        rec["accelerometer"]["offset"][1], rel=1e-8
    )
