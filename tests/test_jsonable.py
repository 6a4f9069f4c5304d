"""rover_hil.jsonable: the one sanitizer of summaries, configs and controller internals."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np

from rover_hil.jsonable import jsonable


def test_numpy_tuples_keys_and_non_finite_become_plain_json() -> None:
    data = {
        1: (np.float64(0.5), np.int32(3), np.bool_(True)),
        "a": np.array([[1.0, math.nan], [math.inf, -2.0]]),
        "b": [float("-inf"), None, "text", 7],
    }
    out = jsonable(data)
    assert out == {
        "1": [0.5, 3, True],
        "a": [[1.0, None], [None, -2.0]],
        "b": [None, None, "text", 7],
    }
    assert type(out["1"][1]) is int and type(out["1"][2]) is bool
    json.dumps(out, allow_nan=False)  # strict JSON


def test_digits_round_floats_only() -> None:
    assert jsonable({"x": [1.23456789, np.float32(0.5), 12]}, digits=3) == {"x": [1.235, 0.5, 12]}
    assert jsonable(np.float64(math.nan), digits=3) is None


def test_dataclasses_become_their_fields() -> None:
    from rover_hil import stats

    out = jsonable(
        {"s": stats.describe([1.0, 2.0, 4.0]), "t": stats.paired_t([1, 2, 3], [1, 2, 3])}
    )
    assert out["s"]["n"] == 3 and out["s"]["mean"] == 7.0 / 3.0
    assert set(out["t"]) == {f.name for f in dataclasses.fields(stats.PairedTest)}
    json.dumps(out, allow_nan=False)  # a zero difference gives a NaN statistic: null here
    assert jsonable(stats.Summary) is stats.Summary  # a class is not an instance
