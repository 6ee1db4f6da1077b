"""The session states of DESIGN section 6, in order; shared by sessions, storage and metrics."""

STATES = (
    "connecting",
    "warmup",
    "collecting",
    "fitting",
    "review",
    "writing",
    "verifying",
    "reconnecting",
    "done",
    "failed",
    "cancelled",
)
TERMINAL = frozenset({"done", "failed", "cancelled"})
#: states in which the device streams and a lost link is waited for (DESIGN section 6)
RECONNECTABLE = frozenset({"warmup", "collecting", "review"})
