"""Product specs (DESIGN section 11): loading, validation, evaluation, resolution."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
from service_fakes import make_record

from station.products import (
    ProductError,
    UnknownProduct,
    evaluate,
    load_product,
    load_products,
    parse_product,
    resolve_product,
    verdict,
)

ROOT = Path(__file__).resolve().parents[2]
PRODUCTS = ROOT / "configs" / "products"


def test_shipped_products_load() -> None:
    products = load_products(PRODUCTS)
    assert {"sim-imu", "ardupilot-fc", "px4-fc"} <= set(products)
    sim = products["sim-imu"]
    lim = sim.limit_of("accelerometer.scale.s_y")
    assert (lim.low, lim.high) == (0.9, 1.1)
    assert sim.limit_of("accelerometer.misalignment.a_zx").low == -0.05
    assert sim.limit_of("accelerometer.std.bias.b_z").high == 0.02
    assert sim.target_uncertainty["accelerometer.std.scale.s_x"] == 5e-4
    ap = products["ardupilot-fc"]
    assert ap.limit_of("accelerometer.scale.s_x").high == 1.2  # ArduPilot's INS_ACCSCAL range
    assert ap.match_kinds == ("ardupilot",)
    # the simulated part's thermal random walk (drivers/simulated/thermal.py ThermalTruth)
    assert sim.thermal_drift_walk == {"accelerometer": 2e-5, "gyroscope": 2e-6}
    assert ap.thermal_drift_walk == {}


def test_the_products_thermal_drift_is_the_thermal_fits_floor() -> None:
    """A thermal session of a product with a drift spec fits with it as the floor."""
    from types import SimpleNamespace

    from station.sessions.phases.thermal_fit import thermal_options

    sim = load_products(PRODUCTS)["sim-imu"]
    plan = SimpleNamespace(thermal=SimpleNamespace(bin_s=3.0))
    opt = thermal_options(SimpleNamespace(cfg=SimpleNamespace(product=sim), plan=plan))
    assert opt.bin_s == 3.0 and opt.drift_walk == {"accelerometer": 2e-5, "gyroscope": 2e-6}
    none = thermal_options(SimpleNamespace(cfg=SimpleNamespace(product=None), plan=plan))
    assert none.drift_walk is None


def test_every_check_names_both_limits_and_passes_a_good_unit() -> None:
    sim = load_product("sim-imu", PRODUCTS)
    checks = evaluate(sim, make_record(1))
    assert len(checks) == len(sim.limits)
    assert all({"name", "key", "value", "low", "high", "unit", "pass"} <= set(c) for c in checks)
    assert all(c["pass"] for c in checks), [c for c in checks if not c["pass"]]
    scale = next(c for c in checks if c["key"] == "accelerometer.scale.s_x")
    assert scale["name"] == "accelerometer scale s_x" and scale["low"] == 0.9
    assert scale["value"] == pytest.approx(make_record(1)["accelerometer"]["scale"][0])
    rms = next(c for c in checks if c["key"] == "accelerometer.residual_rms")
    assert rms["unit"] == "m/s^2" and rms["low"] == 0.0 and rms["high"] == 0.03


def test_a_bad_value_fails_its_own_check_only() -> None:
    sim = load_product("sim-imu", PRODUCTS)
    rec = make_record(2)
    rec["accelerometer"]["scale"][2] = 1.2
    rec["gyroscope"]["std"]["scale"][0] = 0.5
    out = verdict(sim, rec)
    assert out["pass"] is False
    assert sorted(out["failed"]) == ["1σ of gyroscope scale s_x", "accelerometer scale s_z"]
    del rec["gyroscope"]["residual_rms"]
    missing = next(c for c in evaluate(sim, rec) if c["key"] == "gyroscope.residual_rms")
    assert missing["pass"] is False and missing["value"] is None and missing["message"]


def test_limit_is_inclusive_with_a_tolerance_that_does_not_flip() -> None:
    product = parse_product(
        {
            "name": "p",
            "plan": "default",
            "limits": {"residuals": {"accelerometer.residual_rms": 0.03}},
        }
    )
    rec = make_record(0)
    for value, ok in [(0.03, True), (0.03 * (1 + 1e-13), True), (0.0301, False)]:
        rec["accelerometer"]["residual_rms"] = value
        (check,) = [c for c in evaluate(product, rec) if c["key"] == "accelerometer.residual_rms"]
        assert check["pass"] is ok, value


def test_agreement_between_imus_of_one_board() -> None:
    ap = load_product("ardupilot-fc", PRODUCTS)
    a, b = make_record(3), make_record(3)
    a["sensor"] = {"instance": 0, "device_id": 1, "kind": "accel"}
    b["sensor"] = {"instance": 1, "device_id": 2, "kind": "accel"}
    b["accelerometer"]["bias"][0] = a["accelerometer"]["bias"][0] + 0.7  # beyond 0.6
    checks = evaluate(ap, [a, b])
    agree = {c["key"]: c for c in checks if c["kind"] == "agreement"}
    assert agree["accelerometer.bias.b_x"]["value"] == pytest.approx(0.7)
    assert agree["accelerometer.bias.b_x"]["pass"] is False
    assert agree["accelerometer.bias.b_y"]["pass"] is True
    assert agree["accelerometer.bias.b_x"]["name"] == "IMU agreement: accelerometer bias b_x"
    per_imu = [
        c for c in checks if c["kind"] == "parameter" and c["key"] == "accelerometer.scale.s_x"
    ]
    assert [c["imu"] for c in per_imu] == [0, 1] and per_imu[1]["name"].startswith("IMU 1: ")
    assert not any(c["kind"] == "agreement" for c in evaluate(ap, a)), "one IMU: nothing to agree"


def test_same_verdict_whatever_way_the_device_was_named() -> None:
    products = load_products(PRODUCTS)
    rec = make_record(4)
    by_profile = resolve_product(None, products, profile_product="ardupilot-fc")
    by_kind = resolve_product(None, products, device_kind="ardupilot")
    by_name = resolve_product("ardupilot-fc", products, device_kind="sim")
    assert by_profile is by_kind is by_name
    assert verdict(by_profile, copy.deepcopy(rec)) == verdict(by_kind, copy.deepcopy(rec))
    assert resolve_product(None, products, device_kind="serial") is None
    with pytest.raises(UnknownProduct):
        resolve_product("nope", products)
    twice = {
        **products,
        "sim-2": parse_product({"name": "sim-2", "plan": "x", "match": {"kinds": ["sim"]}}),
    }
    with pytest.raises(ProductError, match="all match"):
        resolve_product(None, twice, device_kind="sim")


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"name": "p"}, "say how to calibrate"),
        ({"name": "p", "plan": "d", "colour": 1}, "unknown key"),
        (
            {"name": "p", "plan": "d", "limits": {"parameters": {"accelerometer.tilt": 1}}},
            "unknown key",
        ),
        (
            {"name": "p", "plan": "d", "limits": {"parameters": {"accelerometer.scale": [2, 1]}}},
            "above high",
        ),
        (
            {"name": "p", "plan": "d", "limits": {"parameters": {"accelerometer.scale": [1]}}},
            "range is",
        ),
        ({"name": "p", "plan": "d", "limits": {"std": {"gyroscope.bias": -1}}}, "negative"),
        (
            {"name": "p", "plan": "d", "limits": {"residuals": {"gyroscope.residual_rms": "x"}}},
            "not a finite",
        ),
        ({"name": "p", "plan": "d", "limits": {"spin": {}}}, "unknown limit table"),
        ({"name": "p", "target": {"accelerometer.scale": 0}}, "must be > 0"),
        ({"name": "p", "plan": "d", "thermal": {"walk": 1}}, "drift_walk only"),
        ({"name": "p", "plan": "d", "thermal": {"drift_walk": {"baro": 1}}}, "accelerometer and"),
        ({"name": "p", "plan": "d", "thermal": {"drift_walk": {"gyroscope": -1}}}, ">= 0"),
    ],
)
def test_bad_specs_are_typed_errors(data: dict, message: str) -> None:
    with pytest.raises(ProductError, match=message) as info:
        parse_product(data, source="p.toml")
    assert info.value.code == "bad_product"


def test_axis_overrides_group_and_file_errors(tmp_path: Path) -> None:
    p = parse_product(
        {
            "name": "p",
            "plan": "d",
            "limits": {
                "parameters": {
                    "accelerometer.scale.s_z": [0.99, 1.01],
                    "accelerometer.scale": [0.9, 1.1],
                }
            },
        }
    )
    assert p.limit_of("accelerometer.scale.s_z").low == 0.99
    assert p.limit_of("accelerometer.scale.s_x").low == 0.9
    (tmp_path / "a.toml").write_text('name = "b"\nplan = "d"\n')
    with pytest.raises(ProductError, match="names itself"):
        load_products(tmp_path)
    (tmp_path / "a.toml").write_text("name = \n")
    with pytest.raises(ProductError, match="not valid TOML"):
        load_products(tmp_path)
    with pytest.raises(UnknownProduct):
        load_product("zzz", PRODUCTS)


def test_product_review_is_one_call_and_independent_of_naming() -> None:
    from station.products import product_review

    recs = [make_record(6), make_record(7)]
    by_kind = product_review(recs, device_kind="px4", products_dir=PRODUCTS)
    by_profile = product_review(recs, profile_product="px4-fc", products_dir=PRODUCTS)
    assert by_kind == by_profile and by_kind["product"] == "px4-fc"
    assert any(c["kind"] == "agreement" for c in by_kind["checks"])
    assert product_review(recs, device_kind="serial", products_dir=PRODUCTS) is None


def _held_scale(rec: dict) -> dict:
    """The record of a fit that held the gyro scale at nominal (a face plan's bias model)."""
    rec["gyroscope"]["scale"] = [1.0, 1.0, 1.0]
    rec["gyroscope"]["std"]["scale"] = [None, None, None]
    why = "the motions do not turn the device enough about x, y, z"
    rec["gyroscope"]["held"] = {
        "scale": {
            n: {"value": 1.0, "why": why, "by": "observability"} for n in ("s_x", "s_y", "s_z")
        }
    }
    return rec


def test_a_limit_on_the_std_of_a_held_parameter_fails_as_not_measured() -> None:
    sim = load_product("sim-imu", PRODUCTS)
    assert sim.limit_of("gyroscope.std.scale.s_x") is not None  # the spec limits its 1σ
    out = verdict(sim, _held_scale(make_record(3)))
    checks = {c["key"]: c for c in out["checks"]}
    for axis in ("s_x", "s_y", "s_z"):
        c = checks[f"gyroscope.std.scale.{axis}"]
        # not passed silently: held, not measured, and the text says why it fails
        assert c["pass"] is False and c["held"] is True and c["value"] is None
        assert c["message"].startswith("held, not measured (the motions do not turn")
        assert "cannot be met" in c["message"]
    assert sorted(out["failed"]) == [f"1σ of gyroscope scale {a}" for a in ("s_x", "s_y", "s_z")]
    # the value limit is checked on the value held, and says it was not measured
    value = checks["gyroscope.scale.s_x"]
    assert value["pass"] is True and value["held"] is True and "not measured" in value["message"]
    # the fitted ones are untouched
    assert "held" not in checks["accelerometer.std.scale.s_x"]
    assert checks["accelerometer.std.scale.s_x"]["pass"] is True


def test_a_record_from_before_the_held_markers_is_judged_the_same() -> None:
    # σ 0 and only model_used.held (records stored before the markers): still not measured
    rec = make_record(4)
    rec["gyroscope"]["std"]["scale"] = [0.0, 0.0, 0.0]
    rec["model_used"] = {
        "gyroscope": "bias",
        "requested": {"gyroscope": "full"},
        "held": [
            {
                "sensor": "gyroscope",
                "group": "scale",
                "parameters": ["s_x", "s_y", "s_z"],
                "value": 1.0,
                "why": "the motions do not turn the device enough about x, y, z",
            }
        ],
    }
    c = next(
        c for c in evaluate(load_product("sim-imu", PRODUCTS), rec)
        if c["key"] == "gyroscope.std.scale.s_y"
    )  # fmt: skip
    assert c["pass"] is False and c["held"] is True and "not measured" in c["message"]
