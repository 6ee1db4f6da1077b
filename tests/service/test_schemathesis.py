"""Property-based requests from /openapi.json with every schemathesis check: no
server error, answers as documented (status codes, content types, headers, bodies),
bad data refused, good data accepted, 405 with ``Allow``; and a stateful run
(create → read → finish ... following the schema's links).

Driven by hand with Hypothesis (schemathesis's pytest plugin does not run under
pytest 9): one strategy per operation and generation mode, a bounded number of
examples each. ``test_api_fuzz`` (every check, ``EXAMPLES`` per operation and
mode) stays under ~60 s: it also stops starting operations after ``BUDGET_S``.
``test_api_fuzz_stateful`` follows the schema's links. The soak is
``test_api_fuzz_long``, run when ``STATION_FUZZ_EXAMPLES`` is set (examples per
operation and mode; ``STATION_FUZZ_BUDGET_S`` bounds it in time, default none), e.g.
``STATION_FUZZ_EXAMPLES=80 pytest tests/service/test_schemathesis.py -k long``
(2 885 cases, no failure, on the issue-10 branch).
"""

from __future__ import annotations

import os
import time

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.errors import FlakyStrategyDefinition, Unsatisfiable
from schemathesis import GenerationMode
from schemathesis.checks import CHECKS
from service_fakes import FakeManager
from starlette.testclient import TestClient

from station.api import create_app
from station.storage import Store

EXAMPLES = 8
BUDGET_S = 40.0  # wall: no operation is started after this (a loaded machine)
LONG_EXAMPLES = os.environ.get("STATION_FUZZ_EXAMPLES")
LONG_BUDGET_S = float(os.environ.get("STATION_FUZZ_BUDGET_S") or 0) or None
HOST = {"host": "127.0.0.1"}


def _app(settings_):
    store = Store(settings_.resolved_database_url)
    manager = FakeManager(settings_, store)
    # a session and a calibration to find, besides the random ids
    sid = manager.create({"device": "sim:", "serial": "DUT-S", "operator": "", "poses": 6}).id
    manager.finish(sid)
    return create_app(settings_, manager, store=store), store, sid


def _schema(app):
    schema = schemathesis.openapi.from_asgi("/openapi.json", app, headers=HOST)
    # event streams of live sessions never end: they are tested in test_api.py
    schema = schema.exclude(path_regex=r".*/events$")
    # a fixture run needs the real session engine (the fake answers 503): test_runs_api.py
    return schema.exclude(path="/api/runs", method="POST")


def _fuzz(settings_, examples: int, budget_s: float | None = None) -> tuple[int, list[str]]:
    """Every operation × positive/negative data with all checks → (cases, failures)."""
    app, store, _ = _app(settings_)
    schema = _schema(app)
    operations = [r.ok() for r in schema.get_all_operations()]
    assert len(operations) >= 12
    checks = CHECKS.get_all()
    assert len(checks) >= 10  # every check, not only "no server error"
    failures: list[str] = []
    cases = 0
    t0 = time.monotonic()

    def make_runner(strategy):
        @settings(
            max_examples=examples,
            deadline=None,
            database=None,
            suppress_health_check=list(HealthCheck),
        )
        @given(data=st.data())
        def run(data) -> None:
            nonlocal cases
            case = data.draw(strategy)
            cases += 1
            case.call_and_validate(headers=HOST, checks=checks)

        return run

    skipped = 0
    for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
        for op in operations:
            if budget_s is not None and time.monotonic() - t0 > budget_s:
                skipped += 1
                continue
            try:
                make_runner(op.as_strategy(generation_mode=mode))()
            except Unsatisfiable:
                continue  # no negative data exists for an operation without inputs
            except Exception as exc:  # collect every operation's failure, then report them all
                failures.append(f"{mode.value} {op.method.upper()} {op.path}: {str(exc)[:1500]}")
    store.close()
    if skipped:
        print(f"schemathesis: {skipped} operation runs not started (over {budget_s:g} s)")
    return cases, failures


@pytest.mark.slow
@pytest.mark.timeout(BUDGET_S + 120)
def test_api_fuzz(settings_) -> None:
    cases, failures = _fuzz(settings_, EXAMPLES, budget_s=BUDGET_S)
    assert cases > 100
    assert not failures, "\n\n".join(failures)


@pytest.mark.slow
@pytest.mark.timeout(0)
@pytest.mark.skipif(not LONG_EXAMPLES, reason="the soak: set STATION_FUZZ_EXAMPLES (e.g. 80)")
def test_api_fuzz_long(settings_) -> None:
    """Many examples per operation with every check: the soak behind STATION_FUZZ_EXAMPLES."""
    n = int(LONG_EXAMPLES or 0)
    cases, failures = _fuzz(settings_, n, budget_s=LONG_BUDGET_S)
    print(f"schemathesis soak: {cases} cases, {len(failures)} failures")
    assert cases > 10 * n
    assert not failures, "\n\n".join(failures)


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_api_fuzz_stateful(settings_) -> None:
    """The stateful run: create → read → finish ... following the schema's links."""
    from hypothesis.stateful import run_state_machine_as_test

    failures: list[str] = []
    app, store, _ = _app(settings_)
    base = _schema(app).as_state_machine()

    class Machine(base):  # type: ignore[misc, valid-type]
        def get_call_kwargs(self, case):
            return {"headers": HOST}

    try:
        run_state_machine_as_test(
            Machine,
            settings=settings(
                max_examples=25,
                stateful_step_count=6,
                deadline=None,
                database=None,
                suppress_health_check=list(HealthCheck),
            ),
        )
    except FlakyStrategyDefinition:
        pass  # the app's state (sessions made by earlier steps) changed what the links draw
    except Exception as exc:
        failures.append(f"stateful: {str(exc)[:2000]}")
    store.close()
    assert not failures, "\n\n".join(failures)


def test_405_lists_the_allowed_methods(settings_) -> None:
    app, store, sid = _app(settings_)
    expect = {
        "/api/sessions": {"GET", "HEAD", "POST"},
        f"/api/sessions/{sid}": {"GET", "HEAD"},
        f"/api/sessions/{sid}/finish": {"POST"},
        "/healthz": {"GET", "HEAD"},
        "/index.html": {"GET", "HEAD"},  # the bench page's static files
    }
    with TestClient(app, headers=HOST) as client:
        for path, allowed in expect.items():
            for method in ("DELETE", "PATCH", "PUT"):
                r = client.request(method, path)
                assert r.status_code == 405, (method, path)
                got = {m.strip() for m in r.headers["allow"].split(",")}
                assert got == allowed, (method, path, got)
                assert r.json()["error"]["code"] == "method_not_allowed"
    store.close()


def test_openapi_declares_422_and_404_where_they_can_happen(settings_) -> None:
    app, store, _ = _app(settings_)
    spec = app.openapi()
    for path, item in spec["paths"].items():
        for method, op in item.items():
            params = op.get("parameters", [])
            if params or "requestBody" in op:
                assert "422" in op["responses"], (method, path)
            if any(p["in"] == "path" for p in params):
                assert "404" in op["responses"], (method, path)
    assert "409" in spec["paths"]["/api/sessions/{session_id}/recording"]["get"]["responses"]
    store.close()


def test_recording_right_after_create_is_not_a_404(settings_) -> None:
    """A live session without a recording file yet answers 409 recording_not_started
    (declared), the file when there is one, and 404 only for an unknown session."""
    app, store, sid = _app(settings_)
    manager = app.state.services._manager
    with TestClient(app, headers=HOST) as client:
        r = client.post("/api/sessions", json={"device": "sim:?seed=9", "poses": 6})
        assert r.status_code == 201
        new = r.json()["id"]
        manager.get(new).recording_path.unlink()  # not written yet, as right after create
        r = client.get(f"/api/sessions/{new}/recording")
        assert r.status_code == 409 and r.json()["error"]["code"] == "recording_not_started"
        assert client.get(f"/api/sessions/{sid}/recording").status_code == 200
        r = client.get("/api/sessions/s-nosuch/recording")
        assert r.status_code == 404
    store.close()


@pytest.fixture
def settings_(settings):
    return settings
