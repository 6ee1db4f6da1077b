"""The phases of a session, one module each, run in this order by Session._main:

connect → warmup → collect → fit → review → write → verify, then ``outcome`` settles
(a plan with a ``[thermal]`` table: ``thermal_collect``, ``thermal_fit``, review,
``thermal_write``, ``thermal_verify``);
what the stored records say happened. ``reconnect`` is entered from any live phase
when the device goes away. Each phase is a function ``run(session)`` working on the
session's streams (one per IMU) and its pose sequencer.
"""

from station.sessions.phases import (
    collect,
    connect,
    fit,
    outcome,
    reconnect,
    resume,
    review,
    thermal_collect,
    thermal_fit,
    thermal_verify,
    thermal_write,
    verify,
    warmup,
    write,
)

__all__ = [
    "collect",
    "connect",
    "fit",
    "outcome",
    "reconnect",
    "resume",
    "review",
    "thermal_collect",
    "thermal_fit",
    "thermal_verify",
    "thermal_write",
    "verify",
    "warmup",
    "write",
]
