"""Leave-one-trial-out forward selection over refittable parameters, the structural term
and the catalogued effects, under ``rules.SELECTION_RULES``; Shapley shares."""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from .. import effects as fx
from .. import refit as rf
from .model import STRUCTURE, Model, cv
from .noise import NullNoise, significance
from .rules import RULES, SELECTION_RULES, SelectionRules

PARAM_GROUP = "parameters"  # the refitted parameters as one Shapley player


def _num(v):
    """A float for a record, None when not finite."""
    return float(v) if v is not None and math.isfinite(float(v)) else None


@dataclass(frozen=True)
class Selection:
    """The outcome of the forward selection. selected: the names in the order added;
    steps: every step's record; checks: per candidate its rules when last considered;
    base_mse, final_mse (folds,): held-out MSE of the bare simulator and of the selected
    set; final_fits: the selected set's fold fits."""
    selected: tuple
    steps: list
    checks: dict
    base_mse: np.ndarray
    final_fits: list
    final_mse: np.ndarray


def evaluate(model: Model, null: NullNoise, folds, s2: float, e, given, given_fits,
             given_mse, alpha, rules: SelectionRules = SELECTION_RULES):
    """Fold fits of given + e and the five rules against ``given``; returns
    ((fits, mse, reduction, rules, p, z), check record)."""
    gap = float(given_mse.mean() - s2)
    fits, mse = cv(model, given + (e,), folds, given_fits)
    red = given_mse - mse
    eff = model.cat[e]
    if e == "compression":        # transfers: the same reading in every fold
        signs = [f.mode for f in fits]
        transfers = len(set(signs)) == 1
    else:
        signs = ([np.sign(f.params[e][eff.signed]) for f in fits]
                 if eff.signed is not None else [1.0])
        transfers = len(set(signs)) == 1 and signs[0] != 0
    out = {
        "improves_every_fold": bool((red > 0).all()),
        "closes_gap": bool(gap > 0 and red.mean() >= rules.min_gap_fraction * gap),
        "above_noise": bool(red.mean() >= max(rules.min_noise_fraction * s2,
                                              rules.min_reduction_abs)),
        "transfers": bool(transfers),
    }
    z, pval = significance(model, null, given_fits, fits, folds)
    out["significant"] = bool(pval <= alpha)
    assert tuple(out) == RULES == rules.names
    check = {"given": list(given), "heldout_mse_before": given_mse.tolist(),
             "z": _num(z), "p_value": pval, "alpha": alpha,
             "heldout_mse_after": mse.tolist(), "gap_before": gap,
             "gap_closed": float(red.mean() / gap) if gap > 0 else None,
             **out, "accepted": False}
    return (fits, mse, red, out, pval, z), check


def forward_selection(model: Model, null: NullNoise, folds, sigma: float, candidates,
                      progress=None, rules: SelectionRules = SELECTION_RULES) -> Selection:
    """Forward selection from the bare simulator over ``candidates`` (parameters, the
    structural term, effects): each step adds the passing candidate with the largest mean
    reduction, after the precedence rules (parameters first; the structural term's look
    ahead); stops when none passes."""
    s2 = sigma ** 2
    cur = ()
    cur_fits, cur_mse = cv(model, cur, folds)
    base_mse = cur_mse
    steps, checks = [], {}
    remaining = list(candidates)
    while remaining:
        gap = float(cur_mse.mean() - s2)
        alpha = rules.family_alpha / len(remaining)
        trials_here = {}
        for i_e, e in enumerate(remaining):
            if progress is not None:
                progress(f"diagnose step {len(steps) + 1}", i_e, len(remaining),
                         f"{len(folds)} folds: {e}")
            trials_here[e], checks[e] = evaluate(model, null, folds, s2, e, cur, cur_fits,
                                                 cur_mse, alpha, rules)
        ok = [e for e in remaining if all(trials_here[e][3].values())]
        lookahead = None
        if rules.parameters_first and any(e in rf.REFIT_PARAMS for e in ok):
            ok = [e for e in ok if e in rf.REFIT_PARAMS]
        elif rules.structure_lookahead and STRUCTURE in ok and any(e in fx.NAMES for e in ok):
            # effects before the structural term when they explain it: the term is added
            # only if it still passes once the best passing effect is in
            e_best = max((e for e in ok if e in fx.NAMES),
                         key=lambda e: trials_here[e][2].mean())
            la, _ = evaluate(model, null, folds, s2, STRUCTURE, cur + (e_best,),
                             trials_here[e_best][0], trials_here[e_best][1], alpha, rules)
            still = all(la[3].values())
            lookahead = {"effect": e_best, "structure_still_passes": still,
                         "mean_reduction": float(la[2].mean()), "z": _num(la[5]),
                         **la[3]}
            ok = [STRUCTURE] if still else [e_best]
        steps.append({"given": list(cur), "gap": gap,
                      "alpha": alpha,
                      "candidates": {e: {"mean_reduction": float(trials_here[e][2].mean()),
                                         "z": _num(trials_here[e][5]),
                                         "p_value": trials_here[e][4],
                                         **trials_here[e][3]} for e in remaining},
                      "structure_lookahead": lookahead,
                      "added": None})
        if not ok:
            break
        best = max(ok, key=lambda e: trials_here[e][2].mean())
        steps[-1]["added"] = best
        checks[best]["accepted"] = True
        cur = cur + (best,)
        cur_fits, cur_mse = trials_here[best][0], trials_here[best][1]
        remaining.remove(best)
    return Selection(cur, steps, checks, base_mse, cur_fits, cur_mse)


def shapley(values: dict, players) -> dict:
    """Shapley values of v(S) (dict frozenset -> value) over players."""
    n = len(players)
    out = {}
    for p in players:
        others = [q for q in players if q != p]
        tot = 0.0
        for r in range(n):
            for S in itertools.combinations(others, r):
                w = math.factorial(r) * math.factorial(n - r - 1) / math.factorial(n)
                tot += w * (values[frozenset(S) | {p}] - values[frozenset(S)])
        out[p] = tot
    return out


def shapley_shares(model: Model, folds, selected, base_mse,
                   rules: SelectionRules = SELECTION_RULES) -> dict:
    """Shapley shares of the mean held-out MSE reduction from the bare simulator among the
    accepted effects, the refitted parameters (one player) and the structural term; {} when
    more than rules.max_shapley_effects players."""
    sel_eff = [e for e in selected if e in fx.NAMES]
    sel_par = [e for e in selected if e in rf.REFIT_PARAMS]

    def expand(players):
        return tuple(x for p in players for x in (sel_par if p == PARAM_GROUP else [p]))
    players = (sel_eff + ([PARAM_GROUP] if sel_par else [])
               + ([STRUCTURE] if STRUCTURE in selected else []))
    if not players or len(players) > rules.max_shapley_effects:
        return {}
    vals = {}
    for r in range(len(players) + 1):
        for S in itertools.combinations(players, r):
            _, mse = cv(model, expand(S), folds)
            vals[frozenset(S)] = float(base_mse.mean() - mse.mean())
    return shapley(vals, players)
