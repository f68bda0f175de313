"""Error statistics of a model against a reference, per quantity and sensor class."""
from __future__ import annotations

import numpy as np

from .quantities import CLASSES


def error_stats(err) -> dict:
    """max |e|, 95th percentile of |e| and RMS of e, over all entries (NaN-free)."""
    e = np.abs(np.asarray(err, dtype=float).ravel())
    if not len(e):
        return {"max": None, "p95": None, "rms": None, "n": 0}
    if not np.isfinite(e).all():
        raise ValueError("errors contain NaN or infinity")
    return {"max": float(e.max()), "p95": float(np.percentile(e, 95)),
            "rms": float(np.sqrt(np.mean(e * e))), "n": int(len(e))}


def stats_by_class(model: dict, reference: dict, quantities) -> dict:
    """{quantity: {"all": stats, "neighbour": ..., "free": ..., "sleeve": ...}} over lists of
    per-configuration records (each a dict of (M, 6) arrays with ``sensor_class``)."""
    out = {}
    for q in quantities:
        errs, cls = [], []
        for m, r in zip(model, reference):
            a, b = np.asarray(m[q], float), np.asarray(r[q], float)
            e = a - b
            c = np.asarray(m["sensor_class"])
            if e.shape != c.shape:          # per-module quantities (radius): class = -1
                c = -np.ones(e.shape, dtype=int)
            errs.append(e.ravel())
            cls.append(c.ravel())
        e = np.concatenate(errs) if errs else np.zeros(0)
        c = np.concatenate(cls) if cls else np.zeros(0, dtype=int)
        rec = {"all": error_stats(e)}
        for k, name in enumerate(CLASSES):
            rec[name] = error_stats(e[c == k])
        out[q] = rec
    return out
