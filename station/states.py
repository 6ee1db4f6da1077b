"""The session states of DESIGN section 6, in order; shared by sessions, storage and metrics."""

STATES = (
    "connecting",
    "warmup",
    "collecting",
    "fitting",
    "review",
    "writing",
    "verifying",
    "done",
    "failed",
    "cancelled",
)
TERMINAL = frozenset({"done", "failed", "cancelled"})
