"""Calibration sessions: the state machine, live detection, guidance, write and verify.

```python
from station.sessions import SessionManager, CreateSession
manager = SessionManager(settings, store, profiles)
session = manager.create(CreateSession(device="sim:?speed=50", poses=24, warmup_s=30))
session.snapshot(); manager.finish(session.id); manager.write(session.id, confirm=True)
async for event in session.events.subscribe(): ...
```
"""

from station.sessions.errors import (
    BadPlan,
    BadRequest,
    ConfirmRequired,
    DeviceBusy,
    InvalidState,
    ReviewFailed,
    SessionError,
    SessionNotFound,
    TooFewPosesToFinish,
    UnknownPlan,
    UnknownProfile,
)
from station.sessions.manager import CreateSession, SessionManager
from station.sessions.plans import Plan, list_plans, load_plan
from station.sessions.session import STATES, TERMINAL, Session, SessionConfig

__all__ = [
    "STATES",
    "TERMINAL",
    "BadPlan",
    "BadRequest",
    "ConfirmRequired",
    "CreateSession",
    "DeviceBusy",
    "InvalidState",
    "Plan",
    "ReviewFailed",
    "Session",
    "SessionConfig",
    "SessionError",
    "SessionManager",
    "SessionNotFound",
    "TooFewPosesToFinish",
    "UnknownPlan",
    "UnknownProfile",
    "list_plans",
    "load_plan",
]
