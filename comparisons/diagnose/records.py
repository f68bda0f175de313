"""diagnosis.json's parts: per-candidate comparisons, the held-out path, the gaps, and the
Diagnosis record that carries them with the arrays the figures need."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from spring_model.records import to_json

from .. import effects as fx
from .. import refit as rf
from .data import Data
from .model import STRUCTURE, cv


@dataclass(frozen=True)
class Diagnosis:
    """A diagnosis: ``record`` is the content of diagnosis.json; beside it the arrays the
    figures need: base (the simulated protocol), data (the normalised logs), scale [% of R0
    per simulator unit] and final (T, C) the simulation with the accepted effects."""
    record: dict
    base: object
    data: Data
    scale: float
    final: np.ndarray

    def to_json(self) -> str:
        return to_json(self.record)


def _finite(obj, path="", bad=None):
    """A copy of a record with every non-finite float replaced by None; ``bad`` collects the
    paths replaced."""
    if isinstance(obj, dict):
        return {k: _finite(v, f"{path}/{k}", bad) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v, f"{path}/{i}", bad) for i, v in enumerate(obj)]
    if isinstance(obj, np.ndarray):
        return _finite(obj.tolist(), path, bad)
    if isinstance(obj, (float, np.floating)) and not math.isfinite(float(obj)):
        if bad is not None:
            bad.append(path)
        return None
    return obj


def compare(st, e, selected, final):
    """The selected set without/with candidate e, leave one trial out: (record, the fold
    fits with e, the all-trials fit with e)."""
    model, folds, s2 = st.model, st.folds, st.sigma ** 2
    if e in selected:
        before_set = tuple(x for x in selected if x != e)
        after_set = tuple(selected)
    else:
        before_set, after_set = tuple(selected), tuple(selected) + (e,)
    _, mb = cv(model, before_set, folds)
    fa, ma = cv(model, after_set, folds)
    gap = float(mb.mean() - s2)
    red = float(mb.mean() - ma.mean())
    # a rejected candidate's all-trials fit (record only) starts from the final fit, the
    # way the selection's fold fits start from the fits they extend
    full = model.fit(after_set, st.all_trials, None if e in selected else final)
    return {"accepted": e in selected,
            "compared": {"before": list(before_set), "after": list(after_set)},
            "heldout_rms_before": float(np.sqrt(mb.mean())),
            "heldout_rms_after": float(np.sqrt(ma.mean())),
            "heldout_rms_before_per_fold": np.sqrt(mb).tolist(),
            "heldout_rms_after_per_fold": np.sqrt(ma).tolist(),
            "gap_closed": (red / gap) if gap > 0 else None}, fa, full


def effect_records(st, candidates, selected, final, checks, shap) -> dict:
    out = {}
    for e in candidates:
        eff = st.model.cat[e]
        r, fa, full = compare(st, e, selected, final)
        prm = {}
        for i, nm in enumerate(eff.names):
            fv = [float(f.params[e][i]) for f in fa]
            prm[nm] = {"value": float(full.params[e][i]), "folds": fv,
                       "spread": float(np.max(fv) - np.min(fv)),
                       "bounds": [eff.lower[i], eff.upper[i]]}
        out[e] = {**r, "shapley": float(shap.get(e, 0.0)) if e in selected else 0.0,
                  "params": prm, "selection_check": checks.get(e)}
    return out


def parameter_records(st, params, selected, final, checks) -> tuple:
    """(per mechanical parameter and A, compression or None)."""
    par_rec, comp_rec = {}, None
    sens = st.sens
    for n in st.pnames:
        r, fa, full = compare(st, n, selected, final)
        if n == "compression":
            comp_rec = {**r, "default": sens.mode0,
                        "chosen": (final.mode if n in selected else sens.mode0),
                        "value_if_refitted": full.mode, "folds": [f.mode for f in fa],
                        "choices": [m for m in rf.COMPRESSIONS if m != sens.mode0],
                        "selection_check": checks.get(n)}
            continue
        fv = [math.exp(float(f.params[n][0])) for f in fa]
        v0 = float(rf.param_value(params, n))
        fac = math.exp(float(full.params[n][0]))
        par_rec[n] = {**r, "factor": fac, "factor_folds": fv,
                      "factor_spread": float(np.max(fv) - np.min(fv)),
                      "factor_bounds": list(rf.FACTOR_BOUNDS), "default": v0,
                      "value": v0 * fac, "value_folds": [v0 * f for f in fv],
                      "selection_check": checks.get(n)}
    return par_rec, comp_rec


def heldout_path(st, selected, base_mse) -> list:
    """Held-out RMS after each selection step, from the bare simulator."""
    path, acc = [{"effects": [], "parameters": [],
                  "structure": False, "heldout_rms": float(np.sqrt(base_mse.mean()))}], ()
    for e in selected:
        acc = acc + (e,)
        path.append({"effects": [x for x in acc if x in fx.NAMES],
                     "parameters": [x for x in acc if x in rf.REFIT_PARAMS],
                     "structure": STRUCTURE in acc, "added": e,
                     "heldout_rms": float(np.sqrt(cv(st.model, acc, st.folds)[1].mean()))})
    return path


def name_of(n, final) -> str:
    """A selected name in words."""
    if n == STRUCTURE:
        return "the quasi-static structural term"
    if n == "compression":
        return f"compression {final.mode}"
    if n in rf.REFIT_PARAMS:
        return f"{n} x{math.exp(float(final.params[n][0])):.3g}"
    return n
