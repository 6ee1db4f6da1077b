"""The station's thermal fit against simulated truth."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.simulated.thermal import REFERENCE_C, TemperatureProfile, truth_offset_relative
from station.calibration.errors import InvalidInputError
from station.calibration.thermal import (
    StillSegment,
    ThermalOptions,
    ThermalSpanError,
    eval_polynomial,
    fit_thermal,
    shift_polynomial,
    verify_two_temperatures,
)
from tests.thermal.conftest import segments, session


def test_shift_polynomial_is_exact_and_maps_covariance():
    rng = np.random.default_rng(1)
    c = rng.normal(size=(3, 4))
    cov = np.stack([np.diag(rng.uniform(0.1, 1, 4)) for _ in range(3)])
    t = np.linspace(-10, 60, 15)
    c2, cov2 = shift_polynomial(c, cov, 20.0, 35.0)
    np.testing.assert_allclose(
        eval_polynomial(c2, 35.0, t), eval_polynomial(c, 20.0, t), rtol=1e-10, atol=1e-9
    )
    # the variance of the value at one temperature does not depend on the reference
    v1 = np.array([1, 5.0, 25.0, 125.0])  # T = 25 about 20
    v2 = np.array([1, -10.0, 100.0, -1000.0])  # T = 25 about 35
    assert v1 @ cov[0] @ v1 == pytest.approx(v2 @ cov2[0] @ v2, rel=1e-9)


def test_fit_recovers_the_curves_within_the_bands(faces):
    sim, _, fit = faces
    grid = np.linspace(fit.t_min, fit.t_max, 41)
    for sensor in ("accelerometer", "gyroscope"):
        truth = truth_offset_relative(sim.truth, sensor, grid, fit.t_center)
        fitted = fit.offset(sensor, grid) - fit.offset(sensor, np.array([fit.t_center]))
        sd = fit.offset_std(sensor, grid, relative_to=fit.t_center)
        err = truth - fitted
        # within 4 sigma everywhere but the anchor, where both are zero
        assert np.all(np.abs(err) <= 4 * sd + 1e-12), sensor
        # and a real correction: residual far below the uncorrected change
        assert np.sqrt(np.mean(err**2)) < 0.1 * np.sqrt(np.mean(truth**2)), sensor


def test_gyro_constant_is_the_absolute_offset(faces):
    sim, _, fit = faces
    c, cov = fit.coefficients("gyroscope", REFERENCE_C)
    truth0 = sim.truth.gyro_coef[:, 0] - sim.intrinsics.gyro_bias  # raw offset at 25 °C
    sd0 = np.sqrt(cov[:, 0, 0])
    assert np.all(np.abs(c[:, 0] - truth0) <= 4 * sd0)
    assert fit.gyroscope.constant_known and not fit.accelerometer.constant_known


def test_accel_scale_tempco_is_seen_with_faces_and_not_with_one_pose(faces, one_pose):
    sim, _, fit = faces
    a = fit.accelerometer
    assert a.scale_observable.all()
    assert np.all(np.abs(a.scale_tc - sim.truth.accel_scale_tc) <= 4 * a.scale_tc_std)
    _, _, fit1 = one_pose
    assert not fit1.accelerometer.scale_observable.any()
    assert np.isnan(fit1.accelerometer.scale_tc).all()


def test_record_is_json_and_has_plot_arrays(faces):
    import json

    _, _, fit = faces
    rec = json.loads(json.dumps(fit.to_record()))
    assert rec["schema"] == "station.thermal/1"
    plot = rec["gyroscope"]["plot"]
    n = len(plot["temp"])
    assert n == fit.gyroscope.n_blocks and np.shape(plot["raw"]) == (n, 3)
    assert np.shape(plot["band"]) == (len(plot["grid_temp"]), 3)
    # the raw data follow temperature, the corrected ones do not (cubic trend removed)
    raw, cor, temp = np.array(plot["raw"]), np.array(plot["corrected"]), np.array(plot["temp"])
    v = np.vander(temp - temp.mean(), 4)
    trend_raw = v @ np.linalg.lstsq(v, raw, rcond=None)[0]
    trend_cor = v @ np.linalg.lstsq(v, cor, rcond=None)[0]
    assert np.all(np.ptp(trend_cor, axis=0) < 0.2 * np.ptp(trend_raw, axis=0))


def test_robust_to_knocks():
    sim = session(seed=5, spikes=40)
    fit = fit_thermal(segments(sim))
    clean = fit_thermal(segments(session(seed=5)))
    grid = np.linspace(fit.t_min, fit.t_max, 21)
    for sensor in ("accelerometer", "gyroscope"):
        truth = truth_offset_relative(sim.truth, sensor, grid, fit.t_center)
        err = truth - (fit.offset(sensor, grid) - fit.offset(sensor, np.array([fit.t_center])))
        err_clean = truth - (
            clean.offset(sensor, grid) - clean.offset(sensor, np.array([clean.t_center]))
        )
        assert np.sqrt(np.mean(err**2)) < 2.0 * np.sqrt(np.mean(err_clean**2)) + 1e-6, sensor
    assert fit.accelerometer.outliers.sum() > 0


def test_drift_makes_bands_wider_and_known_drift_is_a_floor():
    a = fit_thermal(segments(session(seed=6, drift=0.0)))
    b = fit_thermal(segments(session(seed=6, drift=3.0)))
    assert np.all(b.gyroscope.std[:, 1] > a.gyroscope.std[:, 1])
    assert b.gyroscope.n_eff.max() < a.gyroscope.n_eff.min()
    spec = fit_thermal(
        segments(session(seed=6, drift=0.0)),
        options=ThermalOptions(drift_walk={"gyroscope": 1e-4}),
    )
    assert np.all(spec.gyroscope.std > a.gyroscope.std)
    assert np.allclose(spec.gyroscope.drift_walk, 1e-4)


def test_short_span_is_refused_with_a_typed_error():
    sim = session(
        seed=1, poses=1, profile=TemperatureProfile(start=20.0, end=21.0, rate=1.0, soak_s=10.0)
    )
    with pytest.raises(ThermalSpanError) as e:
        fit_thermal(segments(sim))
    assert e.value.code == "thermal_span_too_small" and "°C" in e.value.message
    flagged = fit_thermal(
        segments(
            session(seed=1, poses=1, profile=TemperatureProfile(start=20.0, end=30.0, rate=1.0))
        )
    )
    assert any(f["code"] == "thermal_span_short" for f in flagged.flags)


def test_bad_input_is_typed():
    t = np.arange(100) / 10.0
    ok = StillSegment(t, np.zeros((100, 3)), np.zeros((100, 3)), np.linspace(0, 30, 100))
    with pytest.raises(InvalidInputError):
        fit_thermal([])
    with pytest.raises(InvalidInputError):
        fit_thermal([StillSegment(t, np.zeros((100, 2)), ok.gyro, ok.temp)])
    bad = ok.temp.copy()
    bad[3] = np.nan
    with pytest.raises(InvalidInputError, match="temp"):
        fit_thermal([StillSegment(t, ok.accel, ok.gyro, bad)])
    with pytest.raises(InvalidInputError):
        fit_thermal([ok], options=ThermalOptions(bin_s=0.0))


def test_verify_two_temperatures_passes_corrected_and_fails_uncorrected(one_pose):
    _, segs, fit = one_pose
    seg = segs[0]
    lo = seg.temp < fit.t_min + 3
    hi = seg.temp > fit.t_max - 3

    def part(mask):
        return StillSegment(seg.t[mask], seg.accel[mask], seg.gyro[mask], seg.temp[mask], seg.pose)

    res = verify_two_temperatures(part(lo), part(hi), fit=fit, corrected=False)
    assert res["ok"], res
    raw = verify_two_temperatures(part(lo), part(hi), corrected=True)  # raw taken as corrected
    assert not raw["ok"]
    assert raw["sensors"]["gyroscope"]["difference"] != res["sensors"]["gyroscope"]["difference"]


def test_segments_from_intervals_labels_poses_and_fits_like_the_truth(faces):
    from station.calibration.thermal import segments_from_intervals

    _, segs, fit = faces
    t = np.concatenate([s.t for s in segs])
    acc = np.concatenate([s.accel for s in segs])
    gyr = np.concatenate([s.gyro for s in segs])
    temp = np.concatenate([s.temp for s in segs])
    lengths = np.array([len(s.t) for s in segs])
    ends = np.cumsum(lengths)
    starts = ends - lengths
    got = segments_from_intervals(t, acc, gyr, temp, starts, ends)
    # the six faces come back as six labels, in the same grouping as the truth
    truth = [s.pose for s in segs]
    mapping = {}
    for g, w in zip([s.pose for s in got], truth, strict=True):
        assert mapping.setdefault(g, w) == w
    assert len(mapping) == 6
    refit = fit_thermal(got)
    np.testing.assert_allclose(refit.gyroscope.coef, fit.gyroscope.coef, rtol=1e-9, atol=1e-12)
    with pytest.raises(InvalidInputError):
        segments_from_intervals(t, acc, gyr, temp, np.array([5]), np.array([5]))


def test_a_record_too_short_for_the_drift_assumes_none_instead_of_failing() -> None:
    """Fewer block groups than the REML needs (a faces session whose poses were missed):
    the drift intensity is 0, the white variance is still estimated, nothing raises."""
    from station.calibration.thermal_noise import drift_evidence, pooled_drift_intensity

    rng = np.random.default_rng(0)
    tb = np.arange(6, dtype=float) * 2.0
    x = np.column_stack([np.ones(6), tb, tb**2, tb**3, rng.standard_normal(6)])  # 5 columns
    ys = [x @ rng.standard_normal(5) + 0.01 * rng.standard_normal(6) for _ in range(3)]
    ev = drift_evidence([x, x, x], ys, tb, target=1)
    assert ev.parts is None and pooled_drift_intensity([ev]) == 0.0
    assert np.all(np.isfinite(ev.white)) and np.all(ev.white > 0)


def test_the_contract_import_line_still_works() -> None:
    """docs/contracts.md 9.1 imports every thermal name from station.calibration.thermal,
    also those that moved to thermal_onboard and thermal_plan."""
    from station.calibration import thermal_onboard, thermal_plan
    from station.calibration.thermal import (  # noqa: F401
        FirmwarePolynomial,
        StillSegment,
        ThermalFit,
        ThermalOptions,
        ThermalPlan,
        ThermalSpanError,
        ardupilot_learn,
        fit_thermal,
        px4_onboard_fit,
        segments_from_intervals,
        shift_polynomial,
        thermal_progress,
        verify_two_temperatures,
    )

    assert ardupilot_learn is thermal_onboard.ardupilot_learn
    assert ThermalPlan is thermal_plan.ThermalPlan
    with pytest.raises(ImportError):
        from station.calibration.thermal import no_such_name  # noqa: F401
