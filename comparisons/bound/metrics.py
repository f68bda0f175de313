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


def entry_errors(model, reference) -> np.ndarray:
    """Model minus reference per entry; for vectors (last axis 2, e.g. positions) the length
    of the difference. NaN where both sides mark the entry undefined; NaN on one side only
    is an error."""
    a, b = np.asarray(model, float), np.asarray(reference, float)
    if a.shape != b.shape:
        raise ValueError(f"shapes differ: model {a.shape}, reference {b.shape}")
    na, nb = np.isnan(a), np.isnan(b)
    if (na != nb).any():
        raise ValueError("an entry is defined on one side only")
    if a.ndim == 3 and a.shape[-1] == 2:
        return np.linalg.norm(a - b, axis=-1)
    return a - b


def stats_by_class(model: dict, reference: dict, quantities) -> dict:
    """{quantity: {"all": stats, "neighbour": ..., "free": ..., "sleeve": ...}} over lists of
    per-configuration records (each a dict of (M, 6) arrays with ``sensor_class``)."""
    out = {}
    for q in quantities:
        errs, cls = [], []
        for m, r in zip(model, reference):
            e = entry_errors(m[q], r[q])
            c = np.asarray(m["sensor_class"])
            if e.shape != c.shape:          # per-module quantities (radius): class = -1
                c = -np.ones(e.shape, dtype=int)
            keep = ~np.isnan(e)
            errs.append(e[keep].ravel())
            cls.append(c[keep].ravel())
        e = np.concatenate(errs) if errs else np.zeros(0)
        c = np.concatenate(cls) if cls else np.zeros(0, dtype=int)
        rec = {"all": error_stats(e)}
        for k, name in enumerate(CLASSES):
            rec[name] = error_stats(e[c == k])
        out[q] = rec
    return out
