"""Fixtures for the recording tests: small synthetic recordings, no engine needed."""

from __future__ import annotations

import pytest
from rec_helpers import make_samples


@pytest.fixture
def samples():
    return make_samples()
