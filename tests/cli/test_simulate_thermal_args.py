"""``station simulate serial|can --thermal ...``: the flags become ``sim:`` thermal options,
checked by the option table (same messages as a device string)."""

from __future__ import annotations

import argparse

import pytest

from station.cli.thermal_args import add_thermal_args, thermal_options
from station.errors import InputError


def parse(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_thermal_args(p)
    return p.parse_args(list(argv))


def test_no_profile_is_a_constant_temperature() -> None:
    assert thermal_options(parse()) is None
    assert thermal_options(parse("--thermal-from", "5")) is None  # knobs without a profile


def test_flags_become_sim_options() -> None:
    opts = thermal_options(
        parse("--thermal", "ramp", "--thermal-from", "-5", "--thermal-rate", "2")
    )
    assert opts == {"thermal": "ramp", "thermal_from": "-5", "thermal_rate": "2"}
    from drivers.simulated.thermal import ThermalModel

    model = ThermalModel.from_options(opts, 1)
    assert model is not None and model.profile.start == -5.0 and model.profile.rate == 2.0


def test_bad_values_are_refused_in_the_option_tables_words() -> None:
    with pytest.raises(InputError, match=r"thermal_rate='0' .* must be a number > 0"):
        thermal_options(parse("--thermal", "ramp", "--thermal-rate", "0"))
    with pytest.raises(SystemExit):  # argparse: not a profile it knows
        parse("--thermal", "oven")
