"""Where the gap lies: the paper's scale and residual windows, and the structural
remainder per sensor class and window."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from spring_model.errors import InputError
from spring_model.events import event_excess

from .. import effects as fx
from .. import refit as rf
from .data import Data, at_data
from .model import STRUCT_DEGREE, Model
from .rules import SCORE_FROM_S, SELECTION_RULES, SelectionRules


def paper_scale(base: fx.SimBase, data: Data, t_end: float) -> float:
    """Least-squares global scale on t <= t_end over all trials and channels."""
    num = den = 0.0
    for k in range(len(data.trials)):
        m = data.t[k] <= t_end + 1e-9
        s = at_data(base.d, data, k)[m]
        num += float(s @ data.y[k][m])
        den += float(s @ s)
    if den == 0:
        raise InputError("the simulation does not respond before the first event's window "
                         "end; expected a protocol whose first event moves the sensors")
    return num / den


def localisation(base, data: Data, scale, windows, protocol) -> dict:
    model = scale * base.d
    rms = {}
    for c, (m, s) in enumerate(data.channels):
        row = {}
        for name, t0, t1 in windows:
            r = []
            for k in range(len(data.trials)):
                sel = (data.ch[k] == c) & (data.t[k] >= t0 - 1e-9) & (data.t[k] < t1 - 1e-9
                                                                       if math.isfinite(t1)
                                                                       else True)
                r.append((at_data(model, data, k) - data.y[k])[sel])
            r = np.concatenate(r)
            row[name] = float(np.sqrt(np.mean(r ** 2))) if len(r) else None
        rms[f"{m}_{s}"] = row
    events = {}
    for ev in protocol.events:
        per = {}
        for c, (m, s) in enumerate(data.channels):
            real = []
            for k in range(len(data.trials)):
                sel = data.ch[k] == c
                real.append(float(event_excess(data.t[k][sel], data.y[k][sel], ev.time_s,
                                               ev.window_end_s).excess))
            sim = float(event_excess(base.t, model[:, c], ev.time_s, ev.window_end_s).excess)
            per[f"{m}_{s}"] = {"real_mean": float(np.mean(real)), "real_per_trial": real,
                               "simulated": sim, "difference": float(np.mean(real)) - sim}
        # the average of the recorded channels, per trial on the simulation grid
        avg_real = []
        for k in range(len(data.trials)):
            Yk = np.column_stack([np.interp(base.t, data.t[k][data.ch[k] == c],
                                            data.y[k][data.ch[k] == c])
                                  for c in range(len(data.channels))]).mean(axis=1)
            avg_real.append(float(event_excess(base.t, Yk, ev.time_s, ev.window_end_s).excess))
        avg_sim = float(event_excess(base.t, model.mean(axis=1), ev.time_s,
                                     ev.window_end_s).excess)
        events[ev.name] = {"t_event_s": ev.time_s, "window_end_s": ev.window_end_s,
                           "average": {"real_mean": float(np.mean(avg_real)),
                                       "real_per_trial": avg_real, "simulated": avg_sim,
                                       "difference": float(np.mean(avg_real)) - avg_sim},
                           "per_channel": per}
    return {"windows": {n: [t0, (t1 if math.isfinite(t1) else None)] for n, t0, t1 in windows},
            "unit": "% of R0", "scale_pct_per_sim_unit": scale,
            "residual_rms": rms, "event_metric": events}



def grid_cells(t, pred_a, pred_b, cls_of, windows) -> dict:
    """{"class/window": RMS of pred_a - pred_b (T, C)} on the simulation grid, t >= 5 s."""
    sc = t >= SCORE_FROM_S - 1e-9
    T, C = pred_a[sc].shape
    cells = rf.cell_ms(np.repeat(t[sc], C), np.tile(np.arange(C), T),
                       (pred_a - pred_b)[sc].reshape(-1), cls_of, windows)
    return {f"{c}/{w}": math.sqrt(q / n) for (c, w), (q, n) in cells.items()}


def top_cell(cells: dict) -> dict:
    if not cells:
        return {"class": None, "window": None, "rms_pct_of_R0": None}
    k = max(cells, key=cells.get)
    return {"class": k.split("/")[0], "window": k.split("/")[1], "rms_pct_of_R0": cells[k]}


def residual_cells(data: Data, preds, cls_of, windows) -> dict:
    """{(class, window): (sum r**2, n)} of data - model over trials k, preds[k] the model at
    trial k's scored samples (its own fit)."""
    tt, cc, rr = [], [], []
    for k, r in preds:
        sc = data.score[k]
        tt.append(data.t[k][sc])
        cc.append(data.ch[k][sc])
        rr.append(r)
    return rf.cell_ms(np.concatenate(tt), np.concatenate(cc), np.concatenate(rr), cls_of,
                      windows)


def best_refit(model: Model, data: Data, pnames, trials, cls_of, windows):
    """The best refit (all trials) of every refittable parameter under every reading;
    returns its record and the residual cells."""
    mech = tuple(n for n in pnames if n != "compression")
    sets = [mech]
    if "compression" in pnames:
        sets.append(tuple(pnames))
    best = min((model.fit(st, trials) for st in sets), key=lambda f: f.cost)
    pred = model.predict_fit(best)
    cells = residual_cells(data, [(k, (data.y[k] - at_data(pred, data, k))[data.score[k]])
                                   for k in trials], cls_of, windows)
    rec = {"factors": {n: math.exp(float(best.params[n][0])) for n in mech},
           "compression": best.mode or (model.sens.mode0 if model.sens else None),
           "cost": best.cost,
           "note": "every refittable parameter on the second-order expansion (bounds "
                   f"{rf.FACTOR_BOUNDS[0]}..{rf.FACTOR_BOUNDS[1]}), all trials, without the "
                   "structural term, fitted to the data minus the accepted effects' "
                   "contribution in the final fit"}
    return rec, cells




def base_mismatch(st, final, raw_sim, sel_par, sel_struct):
    """(y_base, record): the final model's quasi-static part (refitted parameters, reading,
    structural term; no effect) and where it differs from the parameter file's simulation
    at its best global scale, t >= 5 s."""
    model, base = st.model, st.base
    y_base = final.scale * model.base_for(final.effects, final.x, final.mode, raw_sim).d
    if sel_struct:
        y_base = y_base + model.structure_term(final.struct, final.effects, final.x,
                                               final.mode, raw_sim, nominal=True)
    sc_t = base.t >= SCORE_FROM_S - 1e-9
    k_file = float((base.d[sc_t] * y_base[sc_t]).sum() / max((base.d[sc_t] ** 2).sum(),
                                                             1e-300))
    base_cells = grid_cells(base.t, y_base, k_file * base.d, st.cls_of, st.windows)
    return y_base, {**top_cell(base_cells), "changed": bool(sel_par or sel_struct),
                    "cells": base_cells, "file_scale_pct_per_unit": k_file,
                    "note": "the final model's quasi-static part (refitted parameters, "
                            "reading and structural term, no effect) minus the parameter "
                            "file's simulation at its best global scale, t >= 5 s"}


def structural_remainder(st, final, final_pred, final_fits, y_base, raw_sim, sel_eff,
                         sel_struct, struct_rec, rules: SelectionRules = SELECTION_RULES):
    """(structural record, the term's where): the remainder of the final model per sensor
    class and window; when the structural term is accepted, located on what no refit of
    the parameters explains (the data minus the accepted effects' contribution, refitted
    without the term)."""
    model, data, base, cls_of, windows = st.model, st.data, st.base, st.cls_of, st.windows
    sigma = st.sigma
    s2 = sigma ** 2
    all_trials = st.all_trials
    fin_cells = residual_cells(data, [(k, (data.y[k] - at_data(final_pred, data, k))
                                       [data.score[k]]) for k in all_trials], cls_of, windows)
    ho_cells = residual_cells(data, [(k, -model.heldout_residual(f, k))
                                     for f, (_, k) in zip(final_fits, st.folds)], cls_of,
                              windows)
    bare = model.fit((), all_trials)
    bare_pred = model.predict_fit(bare)
    bare_cells = residual_cells(data, [(k, (data.y[k] - at_data(bare_pred, data, k))
                                        [data.score[k]]) for k in all_trials], cls_of, windows)

    def unexplained(q, n):
        return math.sqrt(max(q / n - s2, 0.0))
    cells = {}
    for key, (q, n) in fin_cells.items():
        hq, hn = ho_cells.get(key, (0.0, 0))
        cells[f"{key[0]}/{key[1]}"] = {
            "residual_rms": math.sqrt(q / n), "unexplained_rms": unexplained(q, n),
            "heldout_residual_rms": math.sqrt(hq / hn) if hn else None,
            "heldout_unexplained_rms": unexplained(hq, hn) if hn else None, "samples": n}
    best = None
    if sel_struct:
        # where: what no refit explains (STRUCT_WHERE): the data minus the accepted effects'
        # contribution in the final fit (final model minus its quasi-static part), then the
        # best refit of every refittable parameter (every reading) to it, no STRUCTURE
        eff_part = final_pred - y_base
        clean = replace(data, y=tuple(data.y[k] - at_data(eff_part, data, k)
                                      for k in range(len(data.trials))))
        best, refit_cells = best_refit(Model(base, clean, sigma, st.scale, st.sens), clean,
                                       st.pnames, all_trials, cls_of, windows)
        best["effects_removed"] = sel_eff
        use_cells = {f"{c}/{w}": {"residual_rms": math.sqrt(q / n),
                                  "unexplained_rms": unexplained(q, n)}
                     for (c, w), (q, n) in refit_cells.items()}
        best["cells"] = {k: v["unexplained_rms"] for k, v in use_cells.items()}
    else:
        use_cells = cells
    top_key = max(use_cells, key=lambda k: use_cells[k]["unexplained_rms"]) if use_cells \
        else None
    if top_key is not None:
        top_c = use_cells[top_key]
        rule = bool(top_c["residual_rms"] ** 2 >= rules.struct_mse_factor * s2
                    and top_c["unexplained_rms"] >= rules.struct_min_pct)
        present = sel_struct or rule
        tc, tw = top_key.split("/")
        text = rf.finding_text(tc, tw, top_c["unexplained_rms"])
        if sel_struct:
            text += (" (a quasi-static mismatch: the structural term was accepted; no refit "
                     "of the parameters explains it)")
        finding = (text if present else
                   f"no structural remainder above the noise (largest: {text}; noise floor "
                   f"{sigma:.2g} % of R0)")
    else:
        present, tc, tw, finding = False, None, None, "no scored samples"
        top_c = {"unexplained_rms": None}
    term, str_where = None, None
    if struct_rec is not None:
        q = (model.structure_term(final.struct, final.effects, final.x, final.mode, raw_sim)
             if sel_struct else np.zeros_like(final_pred))
        q_cells = grid_cells(base.t, q, np.zeros_like(q), cls_of, windows)
        str_where = top_cell(q_cells) if sel_struct else None
        term = {**struct_rec, "accepted": sel_struct, "cells": q_cells, "where": str_where,
                "coefficients": ({f"{m}_{j}": final.struct[c].tolist()
                                  for c, (m, j) in enumerate(data.channels)}
                                 if sel_struct else None),
                "form": f"q_c(t) = sum_p b_cp u(t)**p (p = 1..{STRUCT_DEGREE}), u the active "
                        "module's simulated level minus its level at rest [% of R0]; the "
                        "coefficients in closed form (variable projection) inside every fit",
                "best_refit": best}
    bare_unexp = {f"{c}/{w}": unexplained(q, n) for (c, w), (q, n) in bare_cells.items()}
    structural = {
        "finding": finding, "present": present, "class": tc, "window": tw,
        "unexplained_rms_pct_of_R0": top_c["unexplained_rms"],
        "present_by": ("structural term" if sel_struct else "threshold" if present else None),
        "term": term,
        "cells": cells, "sensor_classes": {f"{m}_{j}": st.classes[(m, j)]
                                           for m, j in data.channels},
        "base_gap": {**top_cell(bare_unexp), "note": "the bare simulator (scale only) before "
                     "any refit or effect: the largest noise-corrected residual RMS cell"},
        "rules": {"mse_factor": rules.struct_mse_factor,
                  "min_unexplained_pct": rules.struct_min_pct, "noise_floor_pct": sigma},
        "model": "final fit on all trials (refitted parameters re-simulated) minus the data, "
                 "t >= 5 s; unexplained = sqrt(max(MSE - noise_floor**2, 0)); heldout_*: the "
                 "same for the leave-one-trial-out fold fits; when the structural term is "
                 "accepted, class/window/unexplained come from term.best_refit instead (the "
                 "data minus the best joint refit of every refittable parameter with the "
                 "accepted effects, without the term)"}
    return structural, str_where
