"""station.jsonsafe: the one numpy → JSON conversion of sessions (snapshots, the guide's
answers) and storage (JSON columns)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from station.jsonsafe import NotJsonable, copy_json, json_safe, plain_json
from station.sessions.session import copy_json as session_copy_json
from station.storage import StorageError
from station.storage import json_safe as storage_json_safe


def _nested() -> dict:
    return {
        "a": np.arange(3, dtype=np.int32),
        "m": np.eye(2),
        "s": np.float32(0.5),
        "b": np.bool_(True),
        "t": (np.int64(7), [np.float64(1.25)]),
        "_private": {"x": 1},
        4: "int key",
    }


def test_plain_json_turns_numpy_into_python_and_keeps_the_rest() -> None:
    src = _nested()
    out = plain_json(src)
    assert out["a"] == [0, 1, 2] and type(out["a"][0]) is int
    assert out["m"] == [[1.0, 0.0], [0.0, 1.0]]
    assert type(out["s"]) is float and out["s"] == 0.5
    assert out["b"] is True
    assert out["t"] == [7, [1.25]] and type(out["t"][0]) is int
    assert out["_private"] == {"x": 1}  # kept unless asked
    assert out[4] == "int key"  # keys keep their type
    json.dumps(out)  # plain JSON now
    # a deep copy: changing it leaves the source alone
    out["_private"]["x"] = 2
    assert src["_private"]["x"] == 1
    # NaN stays NaN (live data says what it measured); unknown types pass through
    marker = object()
    kept = plain_json({"nan": np.float64("nan"), "obj": marker})
    assert math.isnan(kept["nan"]) and kept["obj"] is marker


def test_copy_json_drops_private_keys_at_every_level() -> None:
    out = copy_json({"_skip": 1, "keep": {"_inner": 2, "v": np.int16(3)}, "l": [{"_x": 0}]})
    assert out == {"keep": {"v": 3}, "l": [{}]}
    assert session_copy_json is copy_json  # the session phases import it from session.py


def test_json_safe_is_strict_for_columns() -> None:
    out = json_safe({1: [np.float64("inf"), -np.inf, np.nan, 2.5], "v": np.array([np.nan, 1.0])})
    assert out == {"1": [None, None, None, 2.5], "v": [None, 1.0]}
    json.dumps(out, allow_nan=False)
    assert json_safe({"_kept": (True, None, "s")}) == {"_kept": [True, None, "s"]}
    with pytest.raises(NotJsonable, match="type object"):
        json_safe({"x": object()})


def test_storage_json_safe_raises_storage_error() -> None:
    assert storage_json_safe({"a": np.float32(1.5)}) == {"a": 1.5}
    with pytest.raises(StorageError, match="cannot store a value of type set in a record"):
        storage_json_safe({"x": {1, 2}})
