"""The readable summary of a record: works on minimal and full records alike."""

from __future__ import annotations

from station.record_summary import format_summary


def _sensor(n_mis: int, scale: float) -> dict:
    return {
        "misalignment": [0.001 * (i + 1) for i in range(n_mis)],
        "scale": [scale, scale * 1.01, scale * 0.99],
        "bias": [-32768.5, -32700.25, -32800.0],
        "std": {"misalignment": [1e-4] * n_mis, "scale": [2e-7] * 3, "bias": [0.3, 0.2, 0.1]},
        "residual_rms": 0.0081,
    }


def test_minimal_record():
    text = format_summary({"samples": 10, "rate_hz": 100.0, "static_intervals": 0})
    assert "10 samples at 100 Hz" in text and "Static intervals: 0" in text
    assert "Quality: no flags" in text


def test_full_record():
    record = {
        "schema": "station.calibration/1",
        "model": "tedaldi",
        "gravity": 9.81744,
        "samples": 51175,
        "rate_hz": 100.0,
        "static_intervals": 38,
        "accelerometer": _sensor(3, 1 / 413),
        "gyroscope": _sensor(6, 1 / 4772),
        "units": {"accelerometer": "counts", "gyroscope": "counts"},
        "quality": {"flags": [{"code": "few", "severity": "warning", "message": "only 9 poses"}]},
        "poses": [{"outlier": False}, {"outlier": True}],
        "noise": {"gyroscope": {"angle_random_walk": [1e-4, 2e-4, 3e-4]}},
        "timings_s": {"detect": 0.01, "total": 0.05, "read": 0.2},
        "input": {
            "files": ["a.mat", "g.mat"],
            "format": "imutk",
            "duration_s": 511.7,
            "warnings": ["bridged 1 gap(s)"],
        },
    }
    text = format_summary(record)
    lines = text.splitlines()
    assert lines[0] == "Recording: a.mat + g.mat (imutk), 51175 samples at 100 Hz, 511.7 s"
    assert "    warning: bridged 1 gap(s)" in lines
    for name in ("a_yz", "a_zx", "g_yz", "g_yx", "s_x", "b_z"):
        assert name in text
    assert "0.002421308 ± 2e-07" in text  # 1/413 with its std
    assert "1/scale      [413, 408.91, 417.17] counts per m/s²" in text
    assert "residual RMS 0.0081 m/s²" in text and "residual RMS 0.0081 rad" in text
    assert "[warning] only 9 poses" in text and "Poses left out of the fit" in text
    assert "angle random walk [0.0001, 0.0002, 0.0003] rad/√s" in text
    assert "Time: detect 0.010 s, total 0.050 s, read 0.200 s" in text


def test_flags_are_listed_errors_first_and_held_groups_said():
    record = {
        "samples": 10,
        "rate_hz": 100.0,
        "static_intervals": 10,
        "accelerometer": _sensor(3, 1.0),
        "model_used": {
            "held": [
                {"sensor": "accelerometer", "group": "misalignment", "value": 0.0, "why": "faces"}
            ]
        },
        "quality": {
            "flags": [
                {"code": "u", "severity": "info", "message": "units"},
                {"code": "w", "severity": "warning", "message": "few"},
                {"code": "e", "severity": "error", "message": "bad"},
            ]
        },
    }
    text = format_summary(record)
    assert text.index("[error] bad") < text.index("[warning] few") < text.index("[info] units")
    assert "Held: accelerometer misalignment at 0 (faces)" in text
    assert text.count("held (not determined by the poses)") == 3
    assert "bias = −offset" in text and "imu_tk's B is the offset" in text
    assert "|calibrated acceleration| − g over every still sample" in text


def test_only_the_held_parameters_are_said_held():
    record = {
        "samples": 10,
        "rate_hz": 100.0,
        "static_intervals": 12,
        "accelerometer": _sensor(3, 1.0),
        "model_used": {
            "held": [
                {
                    "sensor": "accelerometer",
                    "group": "misalignment",
                    "parameters": ["a_zx"],
                    "value": 0.0,
                    "why": "no pose tilts y and z together",
                }
            ]
        },
        "quality": {"flags": []},
    }
    text = format_summary(record)
    assert text.count("held (not determined by the poses)") == 1
    held_line = next(ln for ln in text.splitlines() if "held (not determined" in ln)
    assert "a_zx" in held_line
    assert "Held: accelerometer misalignment a_zx at 0 (no pose tilts y and z together)" in text
