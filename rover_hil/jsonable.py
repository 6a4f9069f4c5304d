"""Plain JSON values from what the runtime and the commands produce (one sanitizer for all):
mappings with string keys (dataclass instances as their fields), lists for tuples and arrays,
numpy scalars as Python ones, and null for NaN and infinities (JSON has neither)."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np


def jsonable(obj: Any, digits: int | None = None) -> Any:
    """`obj` as JSON values, recursively; floats rounded to `digits` decimals if given."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v, digits) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v, digits) for v in obj]
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: jsonable(getattr(obj, f.name), digits) for f in dataclasses.fields(obj)}
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist(), digits)
    if isinstance(obj, np.generic):
        return jsonable(obj.item(), digits)
    if isinstance(obj, float):
        if not math.isfinite(obj):
            return None
        return round(obj, digits) if digits is not None else obj
    return obj
