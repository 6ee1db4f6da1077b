"""Thermal write: the thermal parameters of every IMU with read-back, all or nothing.

The write machinery is the multi-position session's (:mod:`station.sessions.phases.write`:
read-back of each value, every IMU rolled back, newest first, when one write fails);
only the order differs: coefficients and ranges of every IMU first, the ENABLE flags
last (drivers/thermal_convention.py: the correction must be complete before it is
switched on; PX4's TC_A_ENABLE / TC_G_ENABLE are shared by the slots, written once).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from station.sessions.phases import write

if TYPE_CHECKING:
    from station.sessions.session import Session


def enable_last(changes: list[tuple[Any, Any]]) -> list[tuple[Any, Any]]:
    """Each name once (its last occurrence), ``*_ENABLE`` after everything else."""
    last = {c.name: k for k, (_, c) in enumerate(changes)}
    unique = [(st, c) for k, (st, c) in enumerate(changes) if last[c.name] == k]
    return [x for x in unique if not x[1].name.endswith("_ENABLE")] + [
        x for x in unique if x[1].name.endswith("_ENABLE")
    ]


def run(s: Session) -> None:
    write.run(s, order=enable_last)
