"""``diagnose``: the stages of the package in order."""
from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np

from spring_model.errors import InputError

from .. import effects as fx
from .. import refit as rf
from ..logs import SensorLogs, normalise
from ..windows import windows_for
from .data import build_data
from .identifiability import identifiability
from .localisation import (base_mismatch, grid_cells, localisation, paper_scale,
                           structural_remainder, top_cell)
from .model import (STRUCTURE, Model, Setup, cv, loo_folds, mirror_groups, simulate_base,
                    verify_expansion)
from .noise import noise_floor, null_noise
from .records import (Diagnosis, DiagnosisRecord, EffectsGap, FinalFit, Gaps, Heldout,
                      NoiseFloor, ParametersGap, RefittedParameters, StructuralGap, _finite,
                      _plain, compare, effect_records, heldout_path, name_of,
                      parameter_records)
from .rules import SELECTION_RULES
from .selection import PARAM_GROUP, forward_selection, shapley_shares


STRUCTURE_TIES = ("none", "mirror")    # the structural term's coefficient sharing


def prepare(logs: SensorLogs, protocol, params, refit, progress=None,
            structure_tie="none") -> Setup:
    """Simulate the protocol, normalise the logs, the noise floor and its bootstrap, the
    paper's scale, the sensitivity of the refittable parameters, the model."""
    norm = normalise(logs)
    base, _, _ = simulate_base(protocol, params, logs.channels)
    data = build_data(norm, base.t)
    sigma = noise_floor(data, base.t)
    null = null_noise(data)
    first = protocol.events[0].window_end_s if protocol.events else base.t[-1]
    scale = paper_scale(base, data, first)
    sens, pnames = None, ()
    if refit:
        sens = rf.sensitivity(protocol, params, data.channels, progress)
        pnames = tuple(n for n in rf.REFIT_PARAMS if n in refit and n in sens.refittable)
    classes = rf.sensor_classes(protocol, params, data.channels)
    return Setup(protocol=protocol, params=params, base=base, data=data, sigma=sigma,
                 null=null, scale=scale, windows=windows_for(protocol), sens=sens,
                 pnames=pnames, classes=classes, cls_of=[classes[c] for c in data.channels],
                 model=Model(base, data, sigma, scale, sens,
                             mirror_groups(protocol, data.channels)
                             if structure_tie == "mirror" else None),
                 folds=loo_folds(data.trials),
                 all_trials=tuple(range(len(data.trials))))


def diagnose(logs: SensorLogs, protocol, params, *, candidates=fx.NAMES,
             refit=rf.REFIT_PARAMS, structure=True, structure_tie="none",
             progress=None) -> Diagnosis:
    """Diagnose the gap between ``logs`` and the simulated ``protocol``.

    candidates : catalogued effects to consider (effects.NAMES or a subset).
    refit : simulator parameters the selection may refit (refit.REFIT_PARAMS or a subset;
        () for none); they compete with the effects in the same forward selection.
    structure : whether the quasi-static structural term (STRUCTURE) is a candidate too
        (needs a protocol with an active module).
    structure_tie : "none" (each channel its own coefficients) or "mirror" (sensors that the
        cluster's mirror symmetry maps onto each other share them, ``mirror_groups``).
    progress : optional callback ``progress(stage, done, total, note)``, once per candidate
        evaluated over the leave-one-trial-out folds (and per sensitivity simulation)."""
    t_start = time.perf_counter()
    rules = SELECTION_RULES
    if structure_tie not in STRUCTURE_TIES:
        raise InputError(f"structure_tie {structure_tie!r}: expected one of "
                         f"{', '.join(STRUCTURE_TIES)}")
    st = prepare(logs, protocol, params, refit, progress, structure_tie)
    loc = localisation(st.base, st.data, st.scale, st.windows, protocol)
    model, folds, sigma = st.model, st.folds, st.sigma
    use_struct = bool(structure) and model.phi is not None
    sel = forward_selection(model, st.null, folds, sigma,
                            [*st.pnames, *([STRUCTURE] if use_struct else []), *candidates],
                            progress, rules)
    selected = list(sel.selected)
    sel_eff = [e for e in selected if e in fx.NAMES]
    sel_par = [e for e in selected if e in rf.REFIT_PARAMS]
    sel_struct = STRUCTURE in selected
    shap = shapley_shares(model, folds, selected, sel.base_mse, rules)
    final = model.fit(tuple(selected), st.all_trials)
    final_fits, final_mse = cv(model, tuple(selected), folds)
    ident = identifiability(st, final, [*st.pnames, *([STRUCTURE] if use_struct else []),
                                        *candidates], rules)

    eff_rec = effect_records(st, candidates, selected, final, sel.checks, shap)
    struct_rec = struct_cmp = None
    if use_struct:        # the structural term's record is a dict of localisation's
        struct_cmp, _, _ = compare(st, STRUCTURE, selected, final)
        struct_rec = {**_plain(struct_cmp), "shapley": float(shap.get(STRUCTURE, 0.0)),
                      "selection_check": sel.checks.get(STRUCTURE)}
    par_rec, comp_rec = parameter_records(st, params, selected, final, sel.checks)
    path = heldout_path(st, selected, sel.base_mse)
    shrink = []
    for e in selected:
        r = (eff_rec[e] if e in eff_rec else struct_cmp if e == STRUCTURE else
             comp_rec if e == "compression" else par_rec[e])
        shrink.append(f"held-out residual RMS falls from {r.heldout_rms_before:.3g} to "
                      f"{r.heldout_rms_after:.3g} % of R0 with {name_of(e, final)}")

    # one re-simulation at the refitted parameters verifies the expansion; the structural
    # remainder is taken on the re-simulated model
    raw_sim, lin_check, th_final = verify_expansion(st, final, sel_par)
    final_pred = model.predict_fit(final, raw=raw_sim)
    # each group's "where": the final model vs the selected set without the group, refitted
    f_np = model.fit(tuple(e for e in selected if e not in sel_par), st.all_trials)
    f_ne = model.fit(tuple(e for e in selected if e not in sel_eff), st.all_trials)
    par_where = top_cell(grid_cells(st.base.t, final_pred, model.predict_fit(f_np),
                                    st.cls_of, st.windows))
    eff_where = top_cell(grid_cells(st.base.t, final_pred,
                                    model.predict_fit(f_ne, raw=raw_sim), st.cls_of,
                                    st.windows))
    y_base, base_where = base_mismatch(st, final, raw_sim, sel_par, sel_struct)
    structural, str_where = structural_remainder(st, final, final_pred, final_fits, y_base,
                                                 raw_sim, sel_eff, sel_struct, struct_rec,
                                                 rules)
    if structural["term"] is not None:
        structural["term"]["tie"] = {
            "kind": structure_tie,
            "groups": {f"{m}_{j}": int(model.group[c])
                       for c, (m, j) in enumerate(st.data.channels)}}
    _, mse_no_par = cv(model, tuple(sel_eff), folds)
    _, mse_no_eff = cv(model, tuple(sel_par), folds)
    gaps = Gaps(
        parameters=ParametersGap(selected=[name_of(n, final) for n in sel_par],
                                 heldout_rms_without=float(np.sqrt(mse_no_par.mean())),
                                 heldout_rms_with=float(np.sqrt(final_mse.mean())),
                                 where=par_where if sel_par else None,
                                 shapley=float(shap.get(PARAM_GROUP, 0.0))),
        effects=EffectsGap(selected=sel_eff,
                           heldout_rms_without=float(np.sqrt(mse_no_eff.mean())),
                           heldout_rms_with=float(np.sqrt(final_mse.mean())),
                           where=eff_where if sel_eff else None),
        structural=StructuralGap(finding=structural["finding"],
                                 present=structural["present"], term_accepted=sel_struct,
                                 heldout_rms_without=(struct_cmp.heldout_rms_before
                                                      if sel_struct else None),
                                 heldout_rms_final=float(np.sqrt(final_mse.mean())),
                                 where=str_where if sel_struct else None,
                                 shapley=float(shap.get(STRUCTURE, 0.0)), noise_floor=sigma),
        base_mismatch=base_where,
        note="heldout_rms_without: the selected set minus the group (refitted, leave one "
             "trial out); where: the sensor class and window the group changes most; "
             "base_mismatch: where the refitted base differs from the parameter file's")
    sens = st.sens
    refitted = RefittedParameters(
        candidates=list(st.pnames), selected=sel_par,
        summary=", ".join(name_of(n, final) for n in sel_par) or "none",
        parameters=par_rec, compression=comp_rec,
        shapley_group=float(shap.get(PARAM_GROUP, 0.0)),
        linearisation_check=lin_check,
        sensitivity_seconds=sens.seconds if sens is not None else 0.0,
        method=("each parameter a factor f in FACTOR_BOUNDS on the parameter file; the "
                "traces expanded to second order in log f from central differences at "
                f"log f = +-{rf.FD_STEP} (mechanical parameters), A exact, the compression "
                "reading a discrete choice re-evaluated on the same trajectories; "
                "competing with the effects in the same forward selection"))
    base_mse = sel.base_mse
    rec = DiagnosisRecord(
        selected_effects=sel_eff,
        verdict=", ".join(sel_eff) if sel_eff else "none",
        verdict_parameters=refitted.summary,
        not_separable=[c["members"] for c in ident["classes"]],
        not_separable_absorbed=[c["absorbed_fraction"] for c in ident["classes"]],
        identifiability=ident,
        refitted_parameters=refitted,
        structural=structural,
        gaps=gaps,
        effects=eff_rec,
        localisation=loc,
        noise_floor=NoiseFloor(rms_pct_of_R0=sigma, method="trial-to-trial RMS about the "
                               "mean of the trials on the simulation grid, t >= 5 s, "
                               "(n - 1) dof"),
        heldout=Heldout(base_rms=float(np.sqrt(base_mse.mean())),
                        final_rms=float(np.sqrt(final_mse.mean())),
                        base_rms_per_fold=np.sqrt(base_mse).tolist(),
                        final_rms_per_fold=np.sqrt(final_mse).tolist(),
                        shrinkage=shrink, path=path,
                        shrinkage_note="each accepted effect or parameter: the selected set "
                                       "without it vs with it; path: in the order of "
                                       "selection"),
        shapley_unit="(% of R0)^2 of mean held-out MSE reduction from the bare simulator",
        forward_selection=sel.steps,
        final_fit=FinalFit(scale_pct_per_sim_unit=final.scale,
                           params={e: v.tolist() for e, v in final.params.items()
                                   if e in fx.NAMES},
                           parameter_factors={n: math.exp(v) for n, v in th_final.items()},
                           compression=final.mode or (sens.mode0 if sens else
                                                      params.sensor.compression)),
        rules=rules.record(st.null.corr_time_s, st.null.block_s, structural["rules"]),
        protocol=protocol.name, trials=list(st.data.trials),
        channels=[list(c) for c in st.data.channels],
        samples_outside_protocol=st.data.n_outside,
        seconds=time.perf_counter() - t_start)
    bad = []
    rec = _finite(rec, "", bad)
    rec = replace(rec, non_finite_replaced=bad)
    return Diagnosis(record=rec, base=st.base, data=st.data, scale=st.scale, final=final_pred)
