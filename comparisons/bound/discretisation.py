"""The FEM's discretisation error where it is largest.

One configuration (the worst sleeved one, with contact) solved at h, h/2 and h/4 through the
cached FEM sweep. Per compared quantity (``quantities.QUANTITIES``, at every sensor):
d1 = Q_h - Q_h/2 and d2 = Q_h/2 - Q_h/4 (the length of the difference for vectors), the
observed order p = log2(rms d1 / rms d2), and Richardson's estimate of the error at h,
|d1| / (1 - 2^-p), as max and RMS over the sensors. A quantity whose differences do not shrink
(p < P_MIN) gets no estimate and says so: it is not in the asymptotic range.
"""
from __future__ import annotations

import math
from dataclasses import asdict

import numpy as np

from spring_model.layout import parse_layout
from spring_model.network import network_for

from .configs import Config
from .metrics import entry_errors
from .quantities import QUANTITIES, fem_quantities

REFINEMENTS = (1, 2, 4)          # h / r
P_MIN = 0.5                      # below this observed order: no Richardson estimate


def _diff(a, b) -> np.ndarray:
    e = np.abs(entry_errors(a, b))
    return e[~np.isnan(e)]


def order_and_error(q_h, q_h2, q_h4) -> dict:
    """Observed order and Richardson error at h from one quantity's three solutions."""
    d1, d2 = _diff(q_h, q_h2), _diff(q_h2, q_h4)
    r1 = float(np.sqrt(np.mean(d1 ** 2))) if len(d1) else 0.0
    r2 = float(np.sqrt(np.mean(d2 ** 2))) if len(d2) else 0.0
    out = {"diff_h_h2": {"max": float(d1.max()) if len(d1) else 0.0, "rms": r1},
           "diff_h2_h4": {"max": float(d2.max()) if len(d2) else 0.0, "rms": r2}}
    if r1 == 0.0 and r2 == 0.0:
        out.update(observed_order=None, error_at_h=0.0, error_at_h_rms=0.0, error_at_h2=0.0,
                   error_at_h2_rms=0.0, asymptotic=True, note="identical on all three meshes")
        return out
    p = math.log2(r1 / r2) if r1 > 0 and r2 > 0 else (math.inf if r2 == 0 else -math.inf)
    out["observed_order"] = p if math.isfinite(p) else None
    if p >= P_MIN:
        # Q_h = Q + C h^p: error at h = d1 / (1 - 2^-p), at h/2 = d2 / (1 - 2^-p)
        f = 1.0 / (1.0 - 2.0 ** (-p)) if math.isfinite(p) else 1.0
        out.update(error_at_h=out["diff_h_h2"]["max"] * f, error_at_h_rms=r1 * f,
                   error_at_h2=out["diff_h2_h4"]["max"] * f, error_at_h2_rms=r2 * f,
                   asymptotic=True)
    else:
        out.update(error_at_h=None, error_at_h_rms=None, error_at_h2=None,
                   error_at_h2_rms=None, asymptotic=False,
                   note=f"differences do not shrink with h (observed order {p:.2f} < "
                        f"{P_MIN}): no estimate")
    return out


def study(config: Config, *, h: float, params, params_text: str, run_sweep, cache_dir=None,
          workers: int = 1, scheduler=None, progress=None) -> dict:
    """The three solves (cached) and the per-quantity record; ``run_sweep`` is
    ``fem_sweep.run_sweep`` (passed in so tests can substitute records)."""
    hs = [h / r for r in REFINEMENTS]
    recs, version = [], None
    for hh in hs:
        sw = run_sweep([config], h=hh, params_text=params_text, cache_dir=cache_dir,
                       workers=workers, scheduler=scheduler, progress=progress)
        if sw["failed"]:
            from .fem_sweep import raise_failures
            raise_failures(sw)
        recs.append(sw["records"][config.id])
        version = sw["code_version"]
    net = network_for(parse_layout(config.layout), params, np.array(config.rest_levels()),
                      sleeve=config.sleeve)
    qs = [fem_quantities(r, net, params) for r in recs]
    per_q = {q: order_and_error(qs[0][q], qs[1][q], qs[2][q]) for q in QUANTITIES}
    return {"configuration": dict(asdict(config), h_values=hs), "h": h,
            "code_version": version,
            "dofs": [r.get("dofs") for r in recs],
            "fem_seconds": [r.get("seconds") for r in recs],
            "quantities": per_q, "p_min": P_MIN,
            "method": "Richardson from h, h/2, h/4: error at h = max |Q_h - Q_h/2| / "
                      "(1 - 2^-p), p = log2(rms(Q_h - Q_h/2) / rms(Q_h/2 - Q_h/4))"}
