"""JSON form of result records: numpy arrays and scalars become lists and numbers, NaN and
infinity are refused (``allow_nan=False``), so a record that reaches a file is valid JSON."""
from __future__ import annotations

import json

import numpy as np


def _default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if hasattr(o, "to_dict"):
        return o.to_dict()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def to_json(obj) -> str:
    """``obj`` (dicts, lists, numbers, numpy arrays) as indented JSON text."""
    return json.dumps(obj, indent=1, default=_default, allow_nan=False)
