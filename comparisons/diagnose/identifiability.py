"""What the accepted model cannot tell apart: identifiability classes at the final fit.

At the final fit (all trials) the accepted model's directions are the columns of its
Jacobian on the scored samples of every trial: the global scale (always free), each
accepted effect's and refitted parameter's continuous parameters (forward differences),
and the structural term's level basis, one column per channel and power. A signature is
a change of the model output on the same samples:
- a candidate not accepted: the change its probe values make (``PROBES``; a gain: each
  channel in turn at 1 + GAIN_PROBE_SD x GAIN_PRIOR_SD; a parameter: a factor
  PARAM_PROBE_FACTOR; the compression reading: each other reading; the structural term:
  each basis column scaled to the structural remainder's threshold, struct_min_pct RMS);
- an accepted player: its contribution at the fitted values (the final model minus the
  same model without it, the other parameters held).
A signature v is absorbed by a set of directions J in the fraction |P_J v|^2 / |v|^2 (P_J
the least-squares projection). It cannot be separated when, for each of its signatures,
that fraction is >= CLASS_ABSORBED or its unabsorbed part's mean square is below
detection (the ``above_noise`` rule's threshold: max(min_noise_fraction sigma^2,
min_reduction_abs)). Its class is the candidate with the smallest set of accepted players
(the absorbers; the scale is always free and never a member) that absorbs it; among sets
of that size the one absorbing the most. Each absorber left out is recorded
(``fraction_without``, ``separable_without``), so that the class is checkably no larger than
needed."""
from __future__ import annotations

import functools
import itertools
import time
from dataclasses import replace

import numpy as np

from .. import effects as fx
from .. import refit as rf
from .data import Data, at_data
from .model import (ORDER, STRUCT_DEGREE, STRUCTURE, Fit, Model, mirror_groups,
                    simulate_base)
from .rules import SCORE_FROM_S, SELECTION_RULES, SelectionRules

CLASS_ABSORBED = 0.99          # >= 99 % of a signature's squared norm absorbed
# probes: each effect at the top of its plausible amplitude (the catalogue's bounds), with
# the catalogue's starting shapes [the catalogue's units]
PROBES = {
    "drift": ((1.0, 30.0), (1.0, 1000.0)),
    "leak": ((0.02,), (0.05,)),
    "transient": ((50.0, 0.6), (50.0, 2.0)),
    "relaxation": ((1.0, 2.0), (1.0, 8.0)),
    "hysteresis": ((0.1,), (0.3,)),
}
GAIN_PROBE_SD = 2.0            # a gain probe: one channel at 1 + 2 GAIN_PRIOR_SD
PARAM_PROBE_FACTOR = 2.0       # a refittable parameter at its upper factor bound
FD_REL = 1e-4                  # forward-difference step, relative (absolute at |x| < 1)


def _fit_without(model, final, e):
    """The final fit without player e, the other parameters held."""
    eff = tuple(n for n in final.effects if n != e)
    _, p = model._unpack(final.effects, final.x)
    x = np.concatenate([[final.x[0]]] + [p[n] for n in eff if n != STRUCTURE])
    return Fit(eff, final.scale, {n: p[n] for n in eff if n != STRUCTURE}, final.cost, x,
               None if e == "compression" else final.mode,
               None if e == STRUCTURE else final.struct)


class _Space:
    """The final fit's samples and predictions: vec(m) stacks m (T, C) at every trial's
    scored samples."""

    def __init__(self, st, final):
        self.st, self.model, self.final = st, st.model, final
        self.ks = st.all_trials
        self.y0 = self.pred(final.effects, final.x)

    def vec(self, m):
        d = self.st.data
        return np.concatenate([at_data(m, d, k)[d.score[k]] for k in self.ks])

    def pred(self, effects, x, mode="final"):
        f = self.final
        return self.vec(self.model.predict(effects, x, f.mode if mode == "final" else mode,
                                           struct=f.struct))

    def with_player(self, e, theta):
        """(effects, x) of the final fit plus e at parameter values theta."""
        model, f = self.model, self.final
        eff = tuple(sorted(f.effects + (e,), key=ORDER.index))
        _, p = model._unpack(f.effects, f.x)
        p[e] = np.asarray(theta, float)
        x = np.concatenate([[f.x[0]]] + [p[n] for n in eff if n != STRUCTURE])
        return eff, x

    def without_player(self, e):
        """(effects, x) of the final fit without e, the other parameters held."""
        model, f = self.model, self.final
        eff = tuple(n for n in f.effects if n != e)
        _, p = model._unpack(f.effects, f.x)
        x = np.concatenate([[f.x[0]]] + [p[n] for n in eff if n != STRUCTURE])
        return eff, x


def _structure_columns(sp: _Space, effects, x) -> list:
    """The structural term's basis (T, P) on each coefficient group's channels, as model
    directions."""
    phi = sp.model.struct_basis(effects, x)
    grp = sp.model.group
    cols = []
    for g in range(sp.model.n_groups):
        for p in range(STRUCT_DEGREE):
            m = np.zeros((len(phi), len(grp)))
            m[:, grp == g] = phi[:, p:p + 1]
            cols.append(sp.vec(m))
    return cols


def _player_columns(sp: _Space) -> dict:
    """{player: [columns]} of the accepted model; 'scale' first."""
    model, f = sp.model, sp.final
    out = {}
    lo = [-np.inf] + [v for e in f.effects for v in model.cat[e].lower]
    hi = [np.inf] + [v for e in f.effects for v in model.cat[e].upper]
    idx, i = {"scale": [0]}, 1
    for e in f.effects:
        n = len(model.cat[e].names)
        idx[e] = list(range(i, i + n))
        i += n
    for name, ii in idx.items():
        cols = []
        for j in ii:
            h = FD_REL * max(1.0, abs(f.x[j]))
            if f.x[j] + h > hi[j]:
                h = -h
            if f.x[j] + h < lo[j]:
                continue
            xp = f.x.copy()
            xp[j] += h
            cols.append((sp.pred(f.effects, xp) - sp.y0) / h)
        if cols:
            out[name] = cols
    if STRUCTURE in f.effects:
        out[STRUCTURE] = _structure_columns(sp, f.effects, f.x)
    return out


def _candidate_signatures(sp: _Space, candidates, struct_pct: float) -> dict:
    """{candidate not accepted: [signatures]}."""
    st, f = sp.st, sp.final
    out = {}
    for e in candidates:
        if e in f.effects:
            continue
        if e == "gain":
            C = len(st.data.channels)
            sigs = []
            for c in range(C):
                g = np.ones(C)
                g[c] += GAIN_PROBE_SD * fx.GAIN_PRIOR_SD
                eff, x = sp.with_player("gain", g)
                sigs.append(sp.pred(eff, x) - sp.y0)
        elif e in PROBES:
            sigs = []
            for theta in PROBES[e]:
                eff, x = sp.with_player(e, theta)
                sigs.append(sp.pred(eff, x) - sp.y0)
        elif e == "compression":
            sigs = []
            for m in rf.COMPRESSIONS:
                if m != (f.mode or st.sens.mode0):
                    sigs.append(sp.pred(tuple(sorted(f.effects + ("compression",),
                                                     key=ORDER.index)), f.x, m) - sp.y0)
        elif e in rf.REFIT_PARAMS:
            eff, x = sp.with_player(e, [np.log(PARAM_PROBE_FACTOR)])
            sigs = [sp.pred(eff, x) - sp.y0]
        elif e == STRUCTURE:
            sigs = []
            for col in _structure_columns(sp, f.effects, f.x):
                rms = float(np.sqrt(np.mean(col ** 2)))
                if rms > 0:
                    sigs.append(col * (struct_pct / rms))
        else:
            continue
        sigs = [s for s in sigs if float(s @ s) > 0]
        if sigs:
            out[e] = sigs
    return out


def _accepted_signatures(sp: _Space) -> dict:
    """{accepted player: [its contribution at the fitted values]} (compression: the final
    model minus the file's reading)."""
    f = sp.final
    out = {}
    for e in f.effects:
        if e == "compression":
            eff = tuple(n for n in f.effects if n != e)
            _, x = sp.without_player(e)
            v = sp.y0 - sp.pred(eff, x, None)
        elif e == STRUCTURE:
            eff, x = sp.without_player(e)
            v = sp.y0 - sp.pred(eff, x)
        else:
            eff, x = sp.without_player(e)
            v = sp.y0 - sp.pred(eff, x)
        if float(v @ v) > 0:
            out[e] = [v]
    return out


def _absorbed(J: np.ndarray | None, v: np.ndarray) -> tuple:
    """(fraction of |v|^2 in span(J), mean square of the unabsorbed part)."""
    if J is None or J.shape[1] == 0:
        return 0.0, float(np.mean(v ** 2))
    nrm = np.linalg.norm(J, axis=0)
    Jn = J[:, nrm > 0] / nrm[nrm > 0]
    coef = np.linalg.lstsq(Jn, v, rcond=None)[0]
    r = v - Jn @ coef
    vv = float(v @ v)
    return max(0.0, 1.0 - float(r @ r) / vv), float(np.mean(r ** 2))


def identifiability(st, final, candidates, rules: SelectionRules = SELECTION_RULES) -> dict:
    """The identifiability record: per signature owner (candidate or accepted player) its
    absorbed fraction by the whole accepted model; the classes; the summary in words."""
    t0 = time.perf_counter()
    sp = _Space(st, final)
    cols = _player_columns(sp)
    detect = max(rules.min_noise_fraction * st.sigma ** 2, rules.min_reduction_abs)
    players = [p for p in cols if p != "scale"]

    owners = {**{e: (s, False) for e, s in _candidate_signatures(sp, candidates,
                                                                  rules.struct_min_pct).items()},
              **{e: (s, True) for e, s in _accepted_signatures(sp).items()}}
    per, classes = {}, []
    for e, (sigs, accepted) in owners.items():
        # an accepted player is judged against the model without it (its own presence
        # changes the other players' directions: with a play, the scale's is H(d), not d)
        cols_e = _player_columns(_Space(st, _fit_without(st.model, final, e))) if accepted \
            else cols

        def judge(sigs, group, cols_e=cols_e):
            J = np.column_stack(cols_e["scale"] + [c for p in group for c in cols_e[p]])
            res = [_absorbed(J, v) for v in sigs]
            frac = min(a for a, _ in res)
            insep = all(a >= CLASS_ABSORBED or ms < detect for a, ms in res)
            return frac, insep, max(ms for _, ms in res)
        pool = [p for p in players if p != e and p in cols_e]
        frac, insep, ms = judge(sigs, pool)
        per[e] = {"accepted": accepted, "absorbed_fraction": frac,
                  "unabsorbed_ms": ms, "separable": not insep}
        if not insep:
            continue
        best = None
        for r in range(len(pool) + 1):
            for S in itertools.combinations(pool, r):
                fS, iS, _ = judge(sigs, S)
                if iS and (best is None or fS > best[1]):
                    best = (S, fS)
            if best is not None:
                break
        S, fS = best
        without = {a: judge(sigs, [b for b in S if b != a]) for a in S}
        members = sorted((e, *S), key=ORDER.index)
        if any(c["members"] == members for c in classes):
            continue
        classes.append({"members": members, "candidate": e, "accepted": accepted,
                        "absorbers": list(S), "absorbed_fraction": fS,
                        "fraction_without": {a: w[0] for a, w in without.items()},
                        "separable_without": {a: not w[1] for a, w in without.items()}})
    for c in classes:
        c["separating"] = separating_protocol(st, final, c, detect, rules.struct_min_pct)
    return {"classes": classes, "signatures": per, "detection_ms": detect,
            "seconds": time.perf_counter() - t0,
            "summary": summary_text(classes),
            "rules": {"absorbed_fraction": CLASS_ABSORBED, "probes": PROBES,
                      "param_probe_factor": PARAM_PROBE_FACTOR,
                      "gain_probe_prior_sd": GAIN_PROBE_SD,
                      "struct_probe_pct": rules.struct_min_pct,
                      "detection": "unabsorbed mean square < max(min_noise_fraction x "
                                   "noise_floor^2, min_reduction_abs)",
                      "scale": "free (a direction of every span, never a class member)"}}


EXPERIMENTS = ("validation7", "rotate7", "revisit7")   # built-in protocols tried for a class


@functools.lru_cache(maxsize=8)
def _experiment_base(protocol, params, channels):
    """The parameter file's simulation of a built-in experiment (cached per process)."""
    return simulate_base(protocol, params, channels)[0]


def _grid_data(base, channels) -> Data:
    """One noise-free pseudo-trial on the simulation grid: every grid sample of every
    channel (y = 0; only the model's directions are used)."""
    T, C = len(base.t), len(channels)
    j = np.repeat(np.arange(T), C)
    c = np.tile(np.arange(C), T)
    return Data(trials=(0,), channels=tuple(channels), y=(np.zeros(T * C),),
                fi=(j * C + c,), w=(np.zeros(T * C),),
                score=(base.t[j] >= SCORE_FROM_S - 1e-9,), t=(base.t[j],), ch=(c,),
                n_outside=0)


def separating_protocol(st, final, cls, detect, struct_pct) -> dict:
    """For a class, the built-in protocol (``EXPERIMENTS``) on which its candidate is
    separable from its absorbers and least absorbed, with the expected absorbed fraction
    (only protocols on the same cluster: layout, sleeve and listener): the same signature
    construction on the protocol simulated with the parameter file, the
    accepted effects at their fitted values, the scale free. A class with a refitted
    parameter among its absorbers, or a parameter as its candidate, is not evaluated (the
    sensitivity of another protocol is not computed)."""
    cand, absorbers = cls["candidate"], cls["absorbers"]
    if cand in rf.REFIT_PARAMS or any(a in rf.REFIT_PARAMS for a in absorbers):
        return {"protocol": None, "expected_absorbed_fraction": None, "per_protocol": {},
                "note": "not evaluated: a refitted parameter in the class"}
    from spring_model.protocol import load_protocol
    keep = tuple(e for e in final.effects if e not in rf.REFIT_PARAMS)
    _, p = st.model._unpack(final.effects, final.x)
    x = np.concatenate([[final.x[0]]] + [p[n] for n in keep if n != STRUCTURE])
    C = len(st.data.channels)
    per = {}
    for name in EXPERIMENTS:
        if name == st.protocol.name:
            continue
        proto = load_protocol(name)
        if (proto.layout, proto.centres, proto.sleeve, proto.listener) != (
                st.protocol.layout, st.protocol.centres, st.protocol.sleeve,
                st.protocol.listener):
            continue                    # another cluster: not an experiment on this one
        base = _experiment_base(proto, st.params, tuple(st.data.channels))
        data = _grid_data(base, st.data.channels)
        tie = (mirror_groups(proto, st.data.channels)
               if st.model.n_groups < len(st.data.channels) else None)
        model = Model(base, data, st.sigma, final.scale, None, tie)
        fit = Fit(keep, final.scale, {e: p[e] for e in keep if e != STRUCTURE}, 0.0, x,
                  None, np.zeros((C, STRUCT_DEGREE + 1)) if STRUCTURE in keep else None)
        sub = replace(st, protocol=proto, base=base, data=data, model=model, sens=None,
                      all_trials=(0,))
        sp = _Space(sub, fit)
        cols = _player_columns(sp)
        if cand in keep:
            sigs = _accepted_signatures(sp).get(cand, [])
            cols = _player_columns(_Space(sub, _fit_without(model, fit, cand)))
        else:
            sigs = _candidate_signatures(sp, (cand,), struct_pct).get(cand, [])
        if not sigs or any(a not in cols for a in absorbers):
            continue
        J = np.column_stack(cols["scale"] + [c for a in absorbers for c in cols[a]])
        res = [_absorbed(J, v) for v in sigs]
        frac = min(a for a, _ in res)
        sep = not all(a >= CLASS_ABSORBED or ms < detect for a, ms in res)
        per[name] = {"absorbed_fraction": frac, "separable": sep}
    ok = {n: v for n, v in per.items() if v["separable"]}
    best = min(ok, key=lambda n: ok[n]["absorbed_fraction"]) if ok else None
    return {"protocol": best,
            "expected_absorbed_fraction": ok[best]["absorbed_fraction"] if best else None,
            "per_protocol": per,
            "note": "the parameter file's simulation of each protocol, the accepted effects "
                    "at their fitted values, the scale free; the structural term on a "
                    "protocol is the level basis of its first command's module"}


def _word(n) -> str:
    return "the structural term" if n == STRUCTURE else n


def summary_text(classes) -> str:
    """The classes in words."""
    if not classes:
        return ("every candidate is separable from the accepted model on this protocol")
    parts = []
    for c in classes:
        who = _word(c["candidate"])
        if c["absorbers"]:
            by = " and ".join(_word(a) for a in c["absorbers"])
            text = (f"{who} cannot be told from {by} on this protocol "
                    f"({100 * c['absorbed_fraction']:.3g} % absorbed, the global scale free)")
            sp_ = c.get("separating") or {}
            if sp_.get("protocol"):
                text += (f"; {sp_['protocol']} would separate it "
                         f"({100 * sp_['expected_absorbed_fraction']:.3g} % absorbed there)")
            parts.append(text)
        else:
            parts.append(f"{who} leaves nothing above detection beyond the global scale on "
                         "this protocol")
    return "; ".join(parts)
