"""``foamsim compare``: bound the spring model's sensor error against the FEM reference.

Pipeline (pure functions on records; files only in ``write_outputs``):
1. the envelope (configs.py) and its seeded split; the FEM sweep (fem_sweep.py, cached);
   the FEM virtual load cell (k_membrane from the membrane pull, k(s) per level); one
   withheld configuration again at h/2 for the FEM's discretisation error;
2. FEM quantities with no fitted parameter (quantities.fem_quantities);
3. spring models: ``defaults`` (the parameter file), ``loadcell`` (k_membrane and a linear
   fit of k(s) from the FEM load cell), ``calibrated`` (k_membrane from the pull, then
   k_internal_min/max, A and the output scale fitted on the calibration set only), and the
   extension (extension.py), calibrated the same way;
4. error statistics on the withheld set per quantity and sensor class, against inflation
   level and the level difference to the neighbour; per-sensor error maps; the largest error
   sources; renders of the worst and a typical withheld configuration.
"""
from __future__ import annotations

import time
import warnings
from dataclasses import asdict, dataclass

import numpy as np

from spring_model.layout import parse_layout
from spring_model.network import network_for
from spring_model.params import Params
from spring_model.records import to_json

from . import extension as ext
from .calibrate import FITTED, QUANTITIES_FITTED, SpringEvaluator, calibrate, with_theta
from .configs import Config, envelope, split
from .fem_sweep import raise_failures
from .metrics import entry_errors, error_stats, stats_by_class
from .quantities import CLASSES, QUANTITIES, UNITS, fem_quantities, sensor_classes

LOADCELL_LEVELS = (0.0, 0.25, 0.5, 0.75, 1.0)
CI_IDS = ("uniform_0.2", "uniform_0.5", "uniform_0.7", "uniform_0.9", "random7_0", "random7_4")
DISC_CONFIG = "uniform_0.7"          # withheld, in both the full set and the CI subset
LEVEL_BINS = (0.0, 0.25, 0.5, 0.75, 1.0001)
DIFF_BINS = (-1.0001, -0.4, -0.1, 0.1, 0.4, 1.0001)
RANKED = ("membrane_strain", "hoop_force", "contact_force", "output")


def select_configs(subset: str) -> list[Config]:
    cfgs = envelope()
    if subset == "full":
        return cfgs
    if subset == "ci":
        return [c for c in cfgs if c.id in CI_IDS]
    raise ValueError(f"subset = {subset!r}: expected 'full' or 'ci'")


# ---------------------------------------------------------------- per-sensor context
def sensor_context(config: Config, network) -> dict:
    """Per-sensor own level, neighbour level difference (NaN unless facing a neighbour), class."""
    lv = np.asarray(config.levels, float)
    nb = network.neighbour
    own = np.repeat(lv[:, None], 6, axis=1)
    diff = np.where(nb >= 0, lv[np.maximum(nb, 0)] - own, np.nan)
    return {"level": own, "level_difference": diff, "sensor_class": sensor_classes(network)}


def binned(errs, key_values, bins) -> list:
    """RMS and max |error| of entries per bin of ``key_values`` (flattened, NaN-free)."""
    out = []
    for lo, hi in zip(bins[:-1], bins[1:]):
        m = (key_values >= lo) & (key_values < hi)
        st = error_stats(errs[m]) if m.any() else {"max": None, "p95": None, "rms": None, "n": 0}
        # the outer edges sit just beyond +-1 so that level 1 falls inside; reported as +-1
        out.append({"lo": round(max(float(lo), -1.0), 3), "hi": round(min(float(hi), 1.0), 3),
                    **st})
    return out


def flat_errors(model_q, ref_q, contexts, q):
    """Concatenated errors of quantity q with their context (entries defined on both sides)."""
    e, lv, dl, cl, cid = [], [], [], [], []
    for (cfg_id, ctx), m, r in zip(contexts, model_q, ref_q):
        err = entry_errors(m[q], r[q])
        if err.ndim == 1:                        # per-module: spread to the sensors' context
            continue
        keep = ~np.isnan(err)
        e.append(err[keep])
        lv.append(ctx["level"][keep])
        dl.append(ctx["level_difference"][keep])
        cl.append(ctx["sensor_class"][keep])
        cid += [cfg_id] * int(keep.sum())
    cat = lambda a: np.concatenate(a) if a else np.zeros(0)
    return cat(e), cat(lv), cat(dl), cat(cl), np.array(cid)


def summary(stats: dict) -> dict:
    """{quantity: {max, p95, rms, n, by_class}} from stats_by_class output."""
    return {q: {**v["all"], "by_class": {c: v[c] for c in CLASSES}} for q, v in stats.items()}


# ---------------------------------------------------------------- error sources
SOURCES = {
    "stronger_neighbour": ("sensors facing a neighbour inflated >= 0.3 above their module",
                           lambda lv, dl, cl: np.nan_to_num(dl, nan=0) >= 0.3),
    "weaker_neighbour": ("sensors facing a neighbour inflated >= 0.3 below their module",
                         lambda lv, dl, cl: np.nan_to_num(dl, nan=0) <= -0.3),
    "similar_neighbour": ("sensors facing a neighbour within 0.1 of their module's level",
                          lambda lv, dl, cl: np.abs(np.nan_to_num(dl, nan=9)) < 0.1),
    "sleeve": ("sensors facing the sleeve", lambda lv, dl, cl: cl == 2),
    "free": ("free sensors (nothing attached)", lambda lv, dl, cl: cl == 1),
    "high_inflation": ("sensors of modules at level >= 0.8",
                       lambda lv, dl, cl: lv >= 0.8),
    "low_inflation": ("sensors of modules at level <= 0.2", lambda lv, dl, cl: lv <= 0.2),
}


def largest_sources(model_q, ref_q, contexts, n=3) -> list:
    """Rank the SOURCES by their excess normalised squared error on the given configs:
    sum over the category's entries of (e^2 - mean e^2), e = error / RMS of the reference,
    averaged over the RANKED quantities."""
    parts = []
    for q in RANKED:
        e, lv, dl, cl, cid = flat_errors(model_q, ref_q, contexts, q)
        refs = np.concatenate([np.ravel(r[q])[np.isfinite(np.ravel(r[q]))] for r in ref_q])
        norm = float(np.sqrt(np.mean(refs ** 2))) or 1.0
        parts.append((q, e / norm, lv, dl, cl, cid, norm))
    rows = []
    for name, (desc, rule) in SOURCES.items():
        excess, total, mean_ratio, per_q, worst = 0.0, 0.0, [], {}, {}
        for q, en, lv, dl, cl, cid, norm in parts:
            m = rule(lv, dl, cl)
            if not m.any():
                continue
            e2 = en ** 2
            excess += float((e2[m] - e2.mean()).sum()) / len(parts)
            total += float(e2[m].sum() / e2.sum()) / len(parts)
            mean_ratio.append(float(e2[m].mean() / e2.mean()))
            per_q[q] = {**error_stats(en[m] * norm), "rms_all": float(np.sqrt(np.mean(e2)) * norm)}
            for c in np.unique(cid[m]):
                mc = m & (cid == c)
                worst[c] = worst.get(c, 0.0) + float(np.sqrt(np.mean(e2[mc]))) / len(parts)
        if not per_q:
            continue
        rows.append({"name": name, "description": desc, "excess_sq_error": excess,
                     "share_of_sq_error": total, "mean_sq_error_ratio": float(np.mean(mean_ratio)),
                     "errors": per_q,
                     "worst_configs": [k for k, _ in sorted(worst.items(),
                                                            key=lambda kv: -kv[1])[:3]]})
    rows.sort(key=lambda r: -r["excess_sq_error"])
    return rows[:n]


# ---------------------------------------------------------------- the pipeline
def loadcell_params(params: Params, lc: dict) -> tuple[Params, dict]:
    """Spring parameters from the FEM's virtual load cell: k_membrane from the membrane pull,
    k_internal_min/max from a linear fit of k(s) (the paper's Fig. 2e procedure)."""
    s = np.asarray(lc["levels"], float)
    k = np.asarray(lc["k_module"], float)
    slope, icpt = np.polyfit(s, k, 1)
    kmin, kmax = max(float(icpt), 1e-3), max(float(icpt + slope), 1e-3)
    p = params.replace(module={"k_membrane": float(lc["k_membrane"]),
                               "k_internal_min": kmin, "k_internal_max": kmax})
    return p, {"k_membrane": float(lc["k_membrane"]), "k_internal_min": kmin,
               "k_internal_max": kmax, "A": params.sensor.A, "scale": 1.0,
               "source": "FEM virtual load cell (fem_reference.loadcell) at the sweep's mesh"}


def disc_error(rec_h, rec_fine, network, params, order) -> dict:
    """Per-quantity discretisation-error estimate at h from h and h/2: the max difference
    times 1 / (1 - 2^-p) (Richardson, observed order p)."""
    qa = fem_quantities(rec_h, network, params)
    qb = fem_quantities(rec_fine, network, params)
    f = 1.0 / (1.0 - 2.0 ** (-order))
    out = {}
    for q in QUANTITIES:
        e = entry_errors(qa[q], qb[q])
        e = np.abs(e[~np.isnan(e)])
        out[q] = {"max": float(e.max() * f) if len(e) else 0.0,
                  "rms": float(np.sqrt(np.mean(e ** 2)) * f) if len(e) else 0.0}
    return out


@dataclass(frozen=True)
class ComparisonResult:
    """``record``: the content of compare.json; ``arrays``: what the figures, the per-sensor
    CSV and the renders need (per-configuration errors, quantities, networks, contexts, the
    calibrated parameters, paths of the cached FEM fields)."""
    record: dict
    arrays: dict

    def to_json(self) -> str:
        return to_json(self.record)


def run(subset="full", *, h=1.0, workers=2, cache_dir=None, params: Params,
        params_text: str, progress=None, renders=True) -> ComparisonResult:
    """The comparison: FEM sweep (cached), calibration, bound on the withheld set.

    progress : optional callback ``progress(stage, done, total, note)`` (the FEM sweep's
        runs, then the calibration and extension stages).
    Raises ConvergenceError when an FEM run found no verified equilibrium, RuntimeError
    when one failed otherwise (the failing configurations named)."""
    def note(stage, text):
        if progress is not None:
            progress(stage, None, None, text)
    from .fem_sweep import run_sweep
    t0 = time.perf_counter()
    cfgs = select_configs(subset)
    sp = split(cfgs)
    by_id = {c.id: c for c in cfgs}
    lc_cfg = Config("loadcell", "loadcell", "single", LOADCELL_LEVELS, False)
    note("compare", f"{len(cfgs)} configurations ({len(sp.calibration)} calibration, "
                    f"{len(sp.withheld)} withheld), mesh {h} mm, {workers} workers")
    sw = run_sweep([lc_cfg] + cfgs, h=h, params_text=params_text, cache_dir=cache_dir,
                   workers=workers, progress=progress)
    disc_cfg = by_id.get(DISC_CONFIG)
    sw_fine = run_sweep([disc_cfg], h=h / 2, params_text=params_text, cache_dir=cache_dir,
                        workers=1, progress=progress) if disc_cfg else None
    for r in (sw, sw_fine):
        if r is not None and r["failed"]:
            raise_failures(r)
    recs = sw["records"]
    lc = recs["loadcell"]

    nets = {c.id: network_for(parse_layout(c.layout), params, np.array(c.rest_levels()),
                              sleeve=c.sleeve) for c in cfgs}
    ctx = {c.id: sensor_context(c, nets[c.id]) for c in cfgs}

    def fem_q(ids, A):
        pa = params.replace(sensor={"A": float(A)})
        return [fem_quantities(recs[i], nets[i], pa) for i in ids]

    cal_ids, held_ids = list(sp.calibration), list(sp.withheld)
    cal_cfgs = [by_id[i] for i in cal_ids]
    held_cfgs = [by_id[i] for i in held_ids]
    km_fem = float(lc["k_membrane"])
    p_km = params.replace(module={"k_membrane": km_fem})

    note("compare", "calibrating on the calibration set")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        cal = calibrate(cal_cfgs, lambda A: fem_q(cal_ids, A), p_km)
        p_cal = with_theta(p_km, [cal.theta[k] for k in FITTED])
        cal_A = calibrate(cal_cfgs, lambda A: fem_q(cal_ids, A), p_km,
                          fixed={"A": params.sensor.A})
        p_cal_A = with_theta(p_km, [cal_A.theta[k] for k in FITTED])
        p_lc, lc_theta = loadcell_params(params, lc)

        def spring_q(cfg_list, p, scale):
            return SpringEvaluator(cfg_list, p).quantities(p, scale=scale)

        models = {
            "calibrated": (p_cal, cal.theta["scale"]),
            "calibrated_A_fixed": (p_cal_A, cal_A.theta["scale"]),
            "defaults": (params, 1.0),
            "loadcell": (p_lc, 1.0),
        }
        held_q, cal_q = {}, {}
        for name, (p, sc) in models.items():
            held_q[name] = spring_q(held_cfgs, p, sc)
            cal_q[name] = spring_q(cal_cfgs, p, sc)
    ref_held = {name: fem_q(held_ids, models[name][0].sensor.A) for name in models}
    ref_cal = {name: fem_q(cal_ids, models[name][0].sensor.A) for name in models}
    qs = list(QUANTITIES)
    hctx = [(i, ctx[i]) for i in held_ids]
    # where the gap lies: over the whole envelope (calibration configurations in-sample),
    # since the withheld families need not contain every kind of sensor neighbourhood
    actx = [(i, ctx[i]) for i in cal_ids + held_ids]
    sources = largest_sources(cal_q["calibrated"] + held_q["calibrated"],
                              ref_cal["calibrated"] + ref_held["calibrated"], actx)

    note("compare", "extensions")
    chosen = ext.choose(sources)
    cands = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for cand in ext.CANDIDATES:
            ex = ext.calibrate_candidate(cand, cal_cfgs, lambda A: fem_q(cal_ids, A), p_km,
                                         cal.theta)
            pe = ex["params"]
            hq = SpringEvaluator(held_cfgs, pe).quantities(pe, scale=ex["theta"]["scale"])
            rq = fem_q(held_ids, pe.sensor.A)
            cands[cand.name] = (ex, summary(stats_by_class(hq, rq, qs)), hq, rq)
    ex = cands[chosen.name][0]
    held_q["extension"], ref_held["extension"] = cands[chosen.name][2], cands[chosen.name][3]

    stats = {name: summary(stats_by_class(held_q[name], ref_held[name], qs)) for name in held_q}
    stats_cal = summary(stats_by_class(cal_q["calibrated"], ref_cal["calibrated"], qs))
    for name in stats:                  # relative RMS: error RMS / reference RMS
        for q in qs:
            refs = np.concatenate([np.ravel(np.linalg.norm(r[q], axis=-1) if np.ndim(r[q]) == 3
                                            else r[q]) for r in ref_held[name]])
            refs = refs[np.isfinite(refs)]
            rr = float(np.sqrt(np.mean(refs ** 2))) if len(refs) else 0.0
            stats[name][q]["rms_relative"] = stats[name][q]["rms"] / rr if rr > 0 else None

    by_level, by_diff = {}, {}
    for q in qs:
        e, lv, dl, cl, _ = flat_errors(held_q["calibrated"], ref_held["calibrated"], hctx, q)
        if not len(e):
            continue
        by_level[q] = binned(e, lv, LEVEL_BINS)
        m = ~np.isnan(dl)
        by_diff[q] = binned(e[m], dl[m], DIFF_BINS)
    # discretisation error against the bound it supports (calibrated withheld max)
    disc = {"config": DISC_CONFIG, "h": h, "h_fine": h / 2,
            "order": recs[held_ids[0]]["mesh_error_estimate"]["observed_order"],
            "study": recs[held_ids[0]]["mesh_error_estimate"]}
    if sw_fine and DISC_CONFIG in sw_fine["records"]:
        est = disc_error(recs[DISC_CONFIG], sw_fine["records"][DISC_CONFIG], nets[DISC_CONFIG],
                         p_cal, disc["order"])
        for q in qs:
            b = stats["calibrated"][q]["max"]
            est[q]["bound_max"] = b
            est[q]["ratio_to_bound"] = est[q]["max"] / b if b else None
            est[q]["below_fifth"] = bool(b and est[q]["max"] < b / 5)
        disc["quantities"] = est
        disc["all_below_fifth"] = all(est[q]["below_fifth"] for q in qs)

    # per-sensor, per-configuration map of the Eq. (1) output error (all configs)
    all_ids = cal_ids + held_ids
    spring_all = cal_q["calibrated"] + held_q["calibrated"]
    fem_all = ref_cal["calibrated"] + ref_held["calibrated"]
    err_map = {i: entry_errors(m["output"], r["output"]) for i, m, r in
               zip(all_ids, spring_all, fem_all)}
    rms_h = {i: float(np.sqrt(np.nanmean(err_map[i] ** 2))) for i in held_ids}
    worst = max(held_ids, key=rms_h.get)
    typical = sorted(held_ids, key=lambda i: rms_h[i])[len(held_ids) // 2]

    top = next((s_ for s_ in sources if s_["name"] in chosen.targets), None)

    def source_rms(hq, rq):
        if top is None:
            return None
        rule = SOURCES[top["name"]][1]
        out = {}
        for q in RANKED:
            e, lv, dl, cl, _ = flat_errors(hq, rq, hctx, q)
            m = rule(lv, dl, cl)
            out[q] = error_stats(e[m]) if m.any() else None
        return out
    ext_source = {"source": top["name"] if top else None,
                  "before": source_rms(held_q["calibrated"], ref_held["calibrated"]),
                  "after": source_rms(held_q["extension"], ref_held["extension"])}
    ext_before = {q: {k: stats["calibrated"][q][k] for k in ("max", "p95", "rms")} for q in qs}
    ext_after = {q: {k: stats["extension"][q][k] for k in ("max", "p95", "rms")} for q in qs}
    res = {
        "subset": subset,
        "calibration_configs": cal_ids, "withheld_configs": held_ids,
        "families": {f: [c.id for c in cfgs if c.family == f]
                     for f in dict.fromkeys(c.family for c in cfgs)},
        "split_rule": sp.rule,
        "configs": {c.id: asdict(c) for c in cfgs},
        "units": UNITS,
        "fem": {"mesh_size": h, "code_version": sw["code_version"],
                "computed": sw["computed"], "cached": sw["cached"],
                "sweep_seconds": sw["seconds"],
                "runs": {i: {k: recs[i].get(k) for k in ("dofs", "seconds", "load_steps",
                                                         "newton_iterations", "max_overlap",
                                                         "overlap_valid", "contact")}
                         for i in all_ids}},
        "fem_loadcell": {k: lc[k] for k in ("levels", "k_module", "k_membrane",
                                            "k_membrane_initial")},
        "fem_discretisation_error": disc,
        "calibrated_parameters": {"k_membrane": km_fem, **cal.theta, "cost": cal.cost,
                                  "nfev": cal.nfev, "success": cal.success,
                                  "k_membrane_source": "FEM membrane pull (fixed, not fitted)",
                                  "fitted_on": "calibration_configs only",
                                  "fitted_quantities": list(QUANTITIES_FITTED)},
        "uncalibrated_parameters": {
            "defaults": {"k_membrane": params.module.k_membrane,
                         "k_internal_min": params.module.k_internal_min,
                         "k_internal_max": params.module.k_internal_max,
                         "A": params.sensor.A, "scale": 1.0},
            "loadcell": lc_theta},
        "calibrated_A_fixed_parameters": {"k_membrane": km_fem, **cal_A.theta,
                                          "cost": cal_A.cost, "success": cal_A.success,
                                          "A_fixed_at": params.sensor.A},
        "bound": {"withheld": stats["calibrated"], "uncalibrated": stats["defaults"],
                  "withheld_A_fixed": stats["calibrated_A_fixed"],
                  "uncalibrated_loadcell": stats["loadcell"], "calibration_set": stats_cal},
        "by_level": by_level, "by_level_difference": by_diff,
        "largest_sources": sources,
        "extension": {"name": ex["name"], "description": ex["description"],
                      "on_its_source": ext_source,
                      "targets": ex["targets"], "parameters": ex["theta"],
                      "withheld_before": ext_before, "withheld_after": ext_after,
                      "rms_change": {q: (ext_after[q]["rms"] / ext_before[q]["rms"] - 1)
                                     if ext_before[q]["rms"] else None for q in qs},
                      "chosen_because": f"addresses the top-ranked source "
                                        f"{next((s['name'] for s in sources if s['name'] in chosen.targets), 'none')}"},
        "extension_candidates": {
            n: {"description": c[0]["description"], "targets": c[0]["targets"],
                "parameters": c[0]["theta"],
                "withheld_after": {q: {k: c[1][q][k] for k in ("max", "p95", "rms")}
                                   for q in qs}} for n, c in cands.items()},
        "renders": {"worst": worst, "typical": typical},
        "seconds": time.perf_counter() - t0,
    }
    arrays = {"err_map": err_map, "recs": recs, "nets": nets, "by_id": by_id,
              "fields": sw["fields"], "held_q": held_q, "ref_held": ref_held,
              "held_ids": held_ids, "ctx": ctx, "params": p_cal,
              "cal_q": cal_q, "ref_cal": ref_cal, "cal_ids": cal_ids}
    return ComparisonResult(record=res, arrays=arrays)
