"""Property-based requests from /openapi.json: no server error, answers as documented.

Driven by hand with Hypothesis (schemathesis's pytest plugin does not run under
pytest 9): one strategy per operation, a bounded number of examples each.
"""

from __future__ import annotations

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from service_fakes import FakeManager

from station.api import create_app
from station.storage import Store

EXAMPLES = 15


@pytest.mark.slow
def test_api_fuzz(settings_) -> None:
    store = Store(settings_.resolved_database_url)
    manager = FakeManager(settings_, store)
    # a session and a calibration to find, besides the random ids
    sid = manager.create({"device": "sim:", "serial": "DUT-S", "operator": "", "poses": 6}).id
    manager.finish(sid)
    app = create_app(settings_, manager, store=store)
    schema = schemathesis.openapi.from_asgi("/openapi.json", app, headers={"host": "127.0.0.1"})
    # event streams of live sessions never end: they are tested in test_api.py
    schema = schema.exclude(path_regex=r".*/events$")
    # a fixture run needs the real session engine (the fake answers 503): test_runs_api.py
    schema = schema.exclude(path="/api/runs", method="POST")
    operations = [r.ok() for r in schema.get_all_operations()]
    assert len(operations) >= 12
    failures: list[str] = []

    def make_runner(strategy):
        @settings(
            max_examples=EXAMPLES,
            deadline=None,
            database=None,
            suppress_health_check=list(HealthCheck),
        )
        @given(data=st.data())
        def run(data) -> None:
            case = data.draw(strategy)
            case.call_and_validate(headers={"host": "127.0.0.1"})

        return run

    for op in operations:
        try:
            make_runner(op.as_strategy())()
        except Exception as exc:  # collect every operation's failure, then report them all
            failures.append(f"{op.method.upper()} {op.path}: {str(exc)[:1500]}")
    store.close()
    assert not failures, "\n\n".join(failures)


@pytest.fixture
def settings_(settings):
    return settings
