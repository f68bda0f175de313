"""JSON form of result records: numpy arrays and scalars become lists and numbers, NaN and
infinity are refused (``allow_nan=False``), so a record that reaches a file is valid JSON."""
from __future__ import annotations

import json
from dataclasses import fields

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


def plain(v):
    """``v`` with records (``to_dict``), dicts and lists converted to plain values, in order."""
    if hasattr(v, "to_dict"):
        return v.to_dict()
    if isinstance(v, dict):
        return {k: plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    return v


class Record:
    """Mixin of frozen dataclass records: ``to_dict`` gives the fields in declaration order."""

    def to_dict(self) -> dict:
        return {f.name: plain(getattr(self, f.name)) for f in fields(self)}
