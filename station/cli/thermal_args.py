"""``--thermal`` and its knobs for the ``station simulate`` peers (serial, CAN): the same
profile options as ``sim:?thermal=`` (drivers/simulated/thermal.py), checked by the
option table (drivers/options.py) so a bad value gets the same message."""

from __future__ import annotations

import argparse

#: CLI flag → sim: option
FLAGS = {
    "thermal_from": "ramp start, °C (5)",
    "thermal_to": "ramp end, °C (45)",
    "thermal_rate": "ramp rate, °C/min (1)",
    "thermal_soak": "soak before the ramp, s (30)",
    "thermal_tau": "self-heating time constant, s (600)",
    "thermal_drift": "random-walk multiplier (1)",
}


def add_thermal_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--thermal",
        choices=("ramp", "selfheat"),
        default=None,
        help="temperature profile (a chamber ramp or self-heating; default: constant 25 °C)",
    )
    for name, text in FLAGS.items():
        p.add_argument("--" + name.replace("_", "-"), dest=name, default=None, help=text)


def thermal_options(args: argparse.Namespace) -> dict[str, str] | None:
    """The ``sim:`` thermal options of the parsed flags (None without ``--thermal``).
    Raises InputError for a value the option table refuses."""
    from drivers.options import BadOption, check_options
    from station.errors import InputError

    if not getattr(args, "thermal", None):
        return None
    opts = {"thermal": str(args.thermal)}
    opts.update({k: str(getattr(args, k)) for k in FLAGS if getattr(args, k, None) is not None})
    try:
        check_options(
            "sim", opts, " ".join(f"--{k.replace('_', '-')} {v}" for k, v in opts.items())
        )
    except BadOption as exc:
        raise InputError(exc.message, hint=exc.hint) from None
    return opts
