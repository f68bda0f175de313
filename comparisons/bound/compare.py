"""``foamsim compare``: bound the spring model's sensor error against the FEM reference.

Pipeline (pure functions on records; files only in the application layer):
1. the envelope (configs.py); the FEM sweep (fem_sweep.py, cached); the FEM virtual load cell
   (k_membrane from the membrane pull, k(s) per level); one configuration again at h/2 for
   the FEM's discretisation error;
2. FEM quantities with no fitted parameter (quantities.fem_quantities); the FEM stands on
   hardware facts only (docs/fem.md);
3. leave-one-family-out folds (configs.folds): in each, the spring model is calibrated on the
   other families only (k_membrane from the FEM pull, k_internal_min/max fitted; A and the
   sensor reading never), the largest error sources are ranked and the extension chosen and
   fitted on that calibration set, and every quantity's error is measured on the family left
   out. The published bound per quantity is the maximum over folds;
4. the Eq. (1) output error as a function of A in [0, 3] for every compression reading
   (withheld sensors of every fold; the FEM side reads A max(squeeze, 0));
5. uncalibrated models (the parameter file's defaults, the load cell's k(s)) on every
   configuration, per-sensor error maps, renders of the worst and a typical withheld one.
"""
from __future__ import annotations

import hashlib
import json
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from spring_model.layout import parse_layout
from spring_model.network import network_for
from spring_model.params import Params
from spring_model.records import to_json

from ..tasks import serial_map
from . import extension as ext
from spring_model.params import COMPRESSIONS

from .calibrate import (FIT_WEIGHTS, PROFILE_RISE, QUANTITIES_FITTED, UNDETERMINED_FACTOR,
                        Calibration, SpringEvaluator, calibrate, fitted_names, with_theta)
from .configs import Config, envelope, folds, nearest_calibration
from .fem_sweep import package_dir, default_cache_dir, raise_failures
from .metrics import entry_errors, error_stats, stats_by_class
from .quantities import CLASSES, QUANTITIES, UNITS, fem_quantities, sensor_classes

LOADCELL_LEVELS = (0.0, 0.25, 0.5, 0.75, 1.0)
# CI subset: >= 1 configuration per family, so that every fold exists
CI_IDS = ("uniform_0.2", "uniform_0.7", "one_neighbour_0.25", "random7_4", "bent_sheet_bent",
          "unequal_centre_low_sleeve")
DISC_CONFIG = "uniform_0.7"          # in both the full set and the CI subset
# The worst sleeved configuration of the full envelope (largest withheld
# Eq. (1) output RMS among the sleeved ones in the full run), solved at h, h/2, h/4 by
# `python -m foamsim.discretisation_check`; its committed result is embedded when current.
DISC_WORST = "unequal_centre_low_sleeve"
PSC_KEYS = ("levels", "k_2d", "k_3d", "k_membrane_2d", "k_membrane_3d", "radius_2d",
            "radius_3d", "assumptions", "k_3d_over_k_2d", "k_m_lt_k_i")
A_GRID = tuple(round(0.1 * k, 10) for k in range(31))      # 0, 0.1, ..., 3.0
LEVEL_BINS = (0.0, 0.25, 0.5, 0.75, 1.0001)
DIFF_BINS = (-1.0001, -0.4, -0.1, 0.1, 0.4, 1.0001)
RANKED = ("membrane_strain", "hoop_force", "squeeze_force", "stretch_force")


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
               "k_internal_max": kmax,
               "source": "FEM virtual load cell (fem_reference.loadcell) at the sweep's mesh"}


@dataclass(frozen=True)
class CommittedStudies:
    """The committed results of the slow studies that ``run`` embeds when they are current:
    their JSON files (None: not run) and the current hash of the plane-strain study's sources
    (``studies.plane_strain_check.code_hash``). Built by the caller (``studies.committed``)."""
    discretisation: Path | None = None      # python -m foamsim.discretisation_check
    uncertainty: Path | None = None         # python -m foamsim.reference_uncertainty
    plane_strain: Path | None = None        # python -m foamsim.plane_strain_check
    plane_strain_hash: str | None = None


def _read(path: Path | None) -> dict | None:
    return json.loads(Path(path).read_text()) if path is not None and Path(path).is_file() else None


def embedded_uncertainty(withheld: dict, version: str, path: Path | None) -> dict:
    """The committed reference-uncertainty study (``uncertainty``, file ``path``) beside this
    run's bound, if it is of the current FEM code; else why not."""
    from . import uncertainty
    rec = _read(path)
    return uncertainty.embed(rec, withheld, version, "python -m foamsim.reference_uncertainty")


def embedded_plane_strain(path: Path | None, current_hash: str | None) -> dict:
    """The committed 3D check of plane strain (``studies.plane_strain_check``, file ``path``):
    its PSC_KEYS, with status "embedded" when its sources' hash is ``current_hash``, else
    "stale" (the values are still shown: the study takes ~12 min)."""
    cmd = "python -m foamsim.plane_strain_check --out docs/data/plane_strain_check.json"
    rec = _read(path)
    if rec is None:
        return {"status": "not run", "command": cmd}
    out = {k: rec.get(k) for k in PSC_KEYS}
    out["status"] = ("embedded" if current_hash is not None and rec.get("code_hash") == current_hash else
                     "stale: its FEM sources changed since it ran")
    out["command"] = cmd
    return out


def embedded_discretisation(h: float, withheld: dict, path: Path | None) -> dict:
    """The committed h / h/2 / h/4 study (``discretisation.study``, file ``path``) beside this
    run's bound, if it is of the current FEM code and this h; else why not."""
    from .fem_sweep import code_version
    cmd = "python -m foamsim.discretisation_check"
    rec = _read(path)
    if rec is None:
        return {"status": "not run", "command": cmd}
    if rec.get("code_version") != code_version():
        return {"status": "stale: the FEM code changed since it ran", "command": cmd}
    # the study's coarsest mesh is h (error at h) or 2 h (error at its middle mesh, h)
    at = "error_at_h" if rec.get("h") == h else "error_at_h2" if rec.get("h") == 2 * h else None
    if at is None:
        return {"status": f"measured at h = {rec.get('h')} mm, this run uses {h} mm",
                "command": cmd}
    rec["error_at_bound_h"] = {"h": h, "key": at}
    for q, r in rec["quantities"].items():
        b = withheld.get(q, {}).get("max")
        e = r.get(at)
        r["error_at_bound_h"] = e
        r["bound_max"] = b
        r["ratio_to_bound"] = e / b if (e is not None and b) else None
        r["below_fifth"] = None if e is None or not b else bool(e < b / 5)
    rec["all_below_fifth"] = all(r["below_fifth"] for r in rec["quantities"].values())
    rec["status"] = "embedded"
    rec["command"] = cmd
    return rec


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


def reading_output(q: dict, mode: str, A: float) -> np.ndarray:
    """Eq. (1) of the spring quantities ``q`` in reading ``mode`` at A (output = |stretch| +
    A part, both parts independent of A)."""
    return q["stretch_abs"] + A * q["compression_parts"][mode]


def output_error_by_A(spring_q: list, fem_q: list, A_values=A_GRID) -> dict:
    """{mode: {A, rms, max, rms_relative}}: the Eq. (1) output error over the given sensors
    (every sensor; the FEM side |stretch| + A max(squeeze, 0)) for each spring-model reading."""
    out = {}
    for mode in COMPRESSIONS:
        rms, mx, rel = [], [], []
        for A in A_values:
            e = np.concatenate([np.ravel(reading_output(m, mode, A)
                                         - (r["stretch_abs"] + A * np.maximum(r["squeeze_force"], 0)))
                                for m, r in zip(spring_q, fem_q)])
            ref = np.concatenate([np.ravel(r["stretch_abs"] + A * np.maximum(r["squeeze_force"], 0))
                                  for r in fem_q])
            rms.append(float(np.sqrt(np.mean(e ** 2))))
            mx.append(float(np.abs(e).max()))
            rr = float(np.sqrt(np.mean(ref ** 2)))
            rel.append(rms[-1] / rr if rr > 0 else None)
        out[mode] = {"A": list(A_values), "rms": rms, "max": mx, "rms_relative": rel}
    return out


def relative_rms(stats: dict, refs: list) -> dict:
    """Adds ``rms_relative`` (error RMS / reference RMS; vectors by length) per quantity."""
    for q in stats:
        v = np.concatenate([np.ravel(np.linalg.norm(r[q], axis=-1) if np.ndim(r[q]) == 3
                                     else r[q]) for r in refs])
        v = v[np.isfinite(v)]
        rr = float(np.sqrt(np.mean(v ** 2))) if len(v) else 0.0
        stats[q]["rms_relative"] = stats[q]["rms"] / rr if rr > 0 and stats[q]["rms"] is not None \
            else None
    return stats


@dataclass(frozen=True)
class ComparisonResult:
    """``record``: the content of compare.json; ``arrays``: what the figures, the per-sensor
    CSV and the renders need (per-configuration errors and quantities of the withheld
    configurations under their fold's calibrated model, networks, contexts, each withheld
    configuration's calibrated parameters, paths of the cached FEM fields)."""
    record: dict
    arrays: dict

    def to_json(self) -> str:
        return to_json(self.record)


def fits_key(fold, keys: dict, params_text: str, model: str = "spring") -> str:
    """Cache key of one fold's fits: its calibration configurations' FEM cache keys (which
    hold the configuration, mesh, FEM code), the load cell's (k_membrane), the whole
    parameter file, the module model fitted and the spring-side code (spring_model,
    comparisons/bound)."""
    h = hashlib.sha256(json.dumps({"cal": [keys[i] for i in fold.calibration],
                                   "loadcell": keys["loadcell"], "params": params_text,
                                   **({"model": model} if model != "spring" else {})},
                                  sort_keys=True).encode())
    for d in ("spring_model", "comparisons.bound"):
        for f in sorted(package_dir(d).glob("*.py")):
            h.update(f.name.encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:20]


def run_fold(fold, by_id, fem_q, ctx, p_km: Params, fits: dict | None = None
             ) -> tuple[dict, dict]:
    """One leave-one-family-out fold: calibration, error sources and extension choice on the
    calibration configurations only; errors on the withheld family. ``fits``: this fold's
    fits from an earlier run of the same inputs (``fits_key``; {"base": Calibration dict,
    "candidates": {name: Calibration dict}}), used instead of fitting. Returns (record,
    arrays; arrays["fits"] the fits made or reused)."""
    cal_cfgs = [by_id[i] for i in fold.calibration]
    held_cfgs = [by_id[i] for i in fold.withheld]
    ref_cal = [fem_q[i] for i in fold.calibration]
    ref_held = [fem_q[i] for i in fold.withheld]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        cal = (Calibration.from_dict(fits["base"]) if fits else
               calibrate(cal_cfgs, ref_cal, p_km))
        p_cal = with_theta(p_km, [cal.theta[k] for k in fitted_names(p_km)])
        ev_cal, ev_held = SpringEvaluator(cal_cfgs, p_cal), SpringEvaluator(held_cfgs, p_cal)
        cal_q = ev_cal.quantities(p_cal)
        held_q = ev_held.quantities(p_cal)
        multistable = {**ev_cal.other_states(p_cal), **ev_held.other_states(p_cal)}
    qs = list(QUANTITIES)
    sources = largest_sources(cal_q, ref_cal, [(i, ctx[i]) for i in fold.calibration])
    cands = ext.candidates_for(sources, p_km.module.model)
    top = next((s_["name"] for s_ in sources if s_["name"] in cands[0].targets), "none")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        old = (fits or {}).get("candidates", {})
        fits = [ext.calibrate_candidate(c, cal_cfgs, ref_cal, p_km, cal.theta,
                                        Calibration.from_dict(old[c.name]) if c.name in old
                                        else None) for c in cands]
        ex = ext.choose_fitted(fits)
        ev_ex = SpringEvaluator(held_cfgs, ex["params"])
        ex_q = ev_ex.quantities(ex["params"])
    before = relative_rms(summary(stats_by_class(held_q, ref_held, qs)), ref_held)
    after = relative_rms(summary(stats_by_class(ex_q, ref_held, qs)), ref_held)
    strip = lambda st: {q: {k: st[q][k] for k in ("max", "p95", "rms", "rms_relative")}  # noqa: E731
                        for q in qs}
    rec = {
        "withheld_family": fold.withheld_family,
        "calibration_configs": list(fold.calibration), "withheld_configs": list(fold.withheld),
        "calibrated_parameters": {"k_membrane": p_km.module.k_membrane, **cal.theta,
                                  "cost": cal.cost, "nfev": cal.nfev, "success": cal.success,
                                  "seconds": cal.seconds, "method": "nelder-mead",
                                  "at_floor": list(cal.at_floor), "at_cap": cal.at_cap,
                                  "profile_factor": cal.profile_factor,
                                  "undetermined": cal.undetermined()},
        # other certified minima of the spring model at the calibrated parameters (a probe,
        # SpringEvaluator.other_states); the bound uses the cold start's state
        "multistable": multistable,
        "bound": strip(before), "bound_by_class": {q: before[q]["by_class"] for q in qs},
        "largest_sources_calibration": sources,
        "extension": {"name": ex["name"], "description": ex["description"],
                      "targets": ex["targets"], "parameters": ex["theta"],
                      "chosen_because": f"lowest calibration cost of the candidates "
                                        f"addressing the top-ranked calibration source {top}",
                      "candidates": [{"name": f["name"], "calibration_cost": f["theta"]["cost"],
                                      "parameters": f["theta"], "fit": f["fit"]}
                                     for f in fits],
                      "base_calibration_cost": cal.cost,
                      "withheld_after": strip(after)},
        "nearest_calibration": {c.id: nearest_calibration(c, cal_cfgs) for c in held_cfgs},
        # configurations whose spring solve needed a perturbed cold start (a symmetric saddle)
        "perturbed_starts": {"calibration_fit": list(cal.perturbed),
                             "calibrated_model": sorted(ev_cal.perturbed | ev_held.perturbed),
                             "extension_fit": list(ex["perturbed"]),
                             "extension_model": sorted(ev_ex.perturbed)},
    }
    made = {"base": asdict(cal), "candidates": {f["name"]: asdict(f["calibration"])
                                                for f in fits}}
    return rec, {"held_q": held_q, "ref_held": ref_held, "params": p_cal, "ext_q": ex_q,
                 "fits": made}


def run(subset="full", *, h=1.0, workers=2, scheduler=None, cache_dir=None, params: Params,
        params_text: str, progress=None, renders=True, mapper=None,
        fit_cache: bool = True, committed: CommittedStudies | None = None) -> ComparisonResult:
    """The comparison: FEM sweep (cached), leave-one-family-out folds, uncalibrated models.

    workers, scheduler : the FEM sweep's Dask cluster (``fem_sweep.run_sweep``): ``workers``
        local process workers, or the running scheduler at address ``scheduler``.
    mapper : runs the folds (``run_fold``, independent tasks; default in this process,
        ``comparisons.tasks.serial_map``; a parallel one gives the same record).
    progress : optional callback ``progress(stage, done, total, note)`` (the FEM sweep's
        runs, then one call per fold as it ends).
    fit_cache : reuse each fold's fits from ``<cache_dir>/fits/<fits_key>.json`` when its
        inputs and the spring-side code are unchanged (written here, as the FEM cache); the
        folds' statistics, probes and figures are recomputed either way.
    committed : the committed slow studies embedded when current (default: none, each
        reported "not run").
    Raises ConvergenceError when an FEM run found no verified equilibrium, RuntimeError
    when one failed otherwise (the failing configurations named)."""
    def note(stage, text, done=None, total=None):
        if progress is not None:
            progress(stage, done, total, text)
    from .fem_sweep import run_sweep
    committed = committed or CommittedStudies()
    t0 = time.perf_counter()
    cfgs = select_configs(subset)
    fds = folds(cfgs)
    by_id = {c.id: c for c in cfgs}
    lc_cfg = Config("loadcell", "loadcell", "single", LOADCELL_LEVELS, False)
    note("compare", f"{len(cfgs)} configurations in {len(fds)} families, mesh {h} mm, "
                    + (f"scheduler {scheduler}" if scheduler else f"{workers} workers"))
    sw = run_sweep([lc_cfg] + cfgs, h=h, params_text=params_text, cache_dir=cache_dir,
                   workers=workers, scheduler=scheduler, progress=progress)
    disc_cfg = by_id.get(DISC_CONFIG)
    sw_fine = run_sweep([disc_cfg], h=h / 2, params_text=params_text, cache_dir=cache_dir,
                        workers=1, scheduler=scheduler, progress=progress) if disc_cfg else None
    for r in (sw, sw_fine):
        if r is not None and r["failed"]:
            raise_failures(r)
    recs = sw["records"]
    lc = recs["loadcell"]
    nets = {c.id: network_for(parse_layout(c.layout), params, np.array(c.rest_levels()),
                              sleeve=c.sleeve) for c in cfgs}
    ctx = {c.id: sensor_context(c, nets[c.id]) for c in cfgs}
    fem_q = {c.id: fem_quantities(recs[c.id], nets[c.id], params) for c in cfgs}
    km_fem = float(lc["k_membrane"])
    p_km = params.replace(module={"k_membrane": km_fem})
    qs = list(QUANTITIES)

    fold_recs, held_ids, held_q, ref_held, ext_q, params_of = [], [], [], [], [], {}
    n_done = [0]

    def fold_done(k, _):
        n_done[0] += 1
        note("compare", f"fold {fds[k].withheld_family} withheld done (calibrated on "
                        f"{len(fds[k].calibration)})", n_done[0], len(fds))
    fit_dir = Path(cache_dir or default_cache_dir()) / "fits"
    fkeys = [fits_key(fd, sw["keys"], params_text, params.module.model) for fd in fds]
    old = []
    for k in fkeys:
        try:
            old.append(json.loads((fit_dir / f"{k}.json").read_text()) if fit_cache else None)
        except (OSError, ValueError):
            old.append(None)
    note("compare", f"{len(fds)} folds: each family withheld in turn ("
                    f"{sum(o is not None for o in old)} with cached fits)", 0, len(fds))
    results = (mapper or serial_map)(run_fold, [(fd, by_id, fem_q, ctx, p_km, o)
                                                for fd, o in zip(fds, old)],
                                     on_done=fold_done)
    for k, o, (_, farr) in zip(fkeys, old, results):
        if o is None and fit_cache:
            fit_dir.mkdir(parents=True, exist_ok=True)
            tmp = fit_dir / f".{k}.json.tmp"
            tmp.write_text(to_json(farr["fits"]))
            tmp.replace(fit_dir / f"{k}.json")
    for fd, (frec, farr) in zip(fds, results):
        fold_recs.append(frec)
        held_ids += list(fd.withheld)
        held_q += farr["held_q"]
        ref_held += farr["ref_held"]
        ext_q += farr["ext_q"]
        params_of.update({i: farr["params"] for i in fd.withheld})
    note("compare", "uncalibrated models and statistics", len(fds), len(fds))
    # published bound: per quantity the maximum over folds of each statistic
    withheld = {}
    for q in qs:
        per = [f["bound"][q] for f in fold_recs]
        withheld[q] = {k: max((v[k] for v in per if v[k] is not None), default=None)
                       for k in ("max", "p95", "rms", "rms_relative")}
        worst = max(range(len(per)), key=lambda i: per[i]["max"] or 0.0)
        withheld[q]["worst_fold"] = fold_recs[worst]["withheld_family"]
    pooled = relative_rms(summary(stats_by_class(held_q, ref_held, qs)), ref_held)
    ext_pooled = relative_rms(summary(stats_by_class(ext_q, ref_held, qs)), ref_held)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        dq = SpringEvaluator(cfgs, params).quantities(params)
        # the load cell's k(s) sets the spring model's internal springs; the pneumatic
        # model has none (its squeeze stiffness follows from the air)
        p_lc, lc_theta = (loadcell_params(params, lc) if not params.module.pneumatic
                          else (None, None))
        lq = SpringEvaluator(cfgs, p_lc).quantities(p_lc) if p_lc is not None else None
    all_ref = [fem_q[c.id] for c in cfgs]
    uncal = relative_rms(summary(stats_by_class(dq, all_ref, qs)), all_ref)
    uncal_lc = (relative_rms(summary(stats_by_class(lq, all_ref, qs)), all_ref)
                if lq is not None else None)

    hctx = [(i, ctx[i]) for i in held_ids]
    by_level, by_diff = {}, {}
    for q in qs:
        e, lv, dl, cl, _ = flat_errors(held_q, ref_held, hctx, q)
        if not len(e):
            continue
        by_level[q] = binned(e, lv, LEVEL_BINS)
        m = ~np.isnan(dl)
        by_diff[q] = binned(e[m], dl[m], DIFF_BINS)
    disc = {"configuration": asdict(disc_cfg) if disc_cfg else None, "config": DISC_CONFIG,
            "h": h, "h_fine": h / 2,
            "order": recs[held_ids[0]]["mesh_error_estimate"]["observed_order"],
            "study": recs[held_ids[0]]["mesh_error_estimate"],
            "note": "this run's estimate: an unloaded uniform configuration at h/2, with the "
                    "order of the mesh study; the worst sleeved configuration at h, h/2, h/4 "
                    "is in worst_sleeved"}
    if disc_cfg is not None:
        disc["configuration"]["h_values"] = [h, h / 2]
    if sw_fine and DISC_CONFIG in sw_fine["records"]:
        est = disc_error(recs[DISC_CONFIG], sw_fine["records"][DISC_CONFIG], nets[DISC_CONFIG],
                         params, disc["order"])
        for q in qs:
            b = withheld[q]["max"]
            est[q]["bound_max"] = b
            est[q]["ratio_to_bound"] = est[q]["max"] / b if b else None
            est[q]["below_fifth"] = bool(b and est[q]["max"] < b / 5)
        disc["quantities"] = est
        disc["all_below_fifth"] = all(est[q]["below_fifth"] for q in qs)
    disc["worst_sleeved"] = embedded_discretisation(h, withheld, committed.discretisation)
    unc = embedded_uncertainty(withheld, sw["code_version"], committed.uncertainty)

    err_map = {i: entry_errors(m["output"], r["output"]) for i, m, r in
               zip(held_ids, held_q, ref_held)}
    rms_h = {i: float(np.sqrt(np.nanmean(err_map[i] ** 2))) for i in held_ids}
    worst = max(held_ids, key=rms_h.get)
    typical = sorted(held_ids, key=lambda i: rms_h[i])[len(held_ids) // 2]
    by_A = output_error_by_A(held_q, ref_held)
    k13 = A_GRID.index(params.sensor.A) if params.sensor.A in A_GRID else None
    mode = params.sensor.compression
    headline = {"compression": mode, "A": params.sensor.A,
                "rms": by_A[mode]["rms"][k13] if k13 is not None else None,
                "max": by_A[mode]["max"][k13] if k13 is not None else None,
                "rms_relative": by_A[mode]["rms_relative"][k13] if k13 is not None else None}
    strip = lambda st: {q: {k: st[q][k] for k in ("max", "p95", "rms", "rms_relative")}  # noqa: E731
                        for q in qs}
    # the extension, pooled over folds (each fold chose and fitted its own on its calibration)
    chosen = sorted({f["extension"]["name"] for f in fold_recs})
    fitted = fitted_names(params)
    res = {
        "subset": subset,
        "model": params.module.model,
        "families": {f: [c.id for c in cfgs if c.family == f]
                     for f in dict.fromkeys(c.family for c in cfgs)},
        "configs": {c.id: asdict(c) for c in cfgs},
        "units": UNITS,
        "gas_map": "hardware_radius",
        "A_fitted": False,
        "fem": {"mesh_size": h, "code_version": sw["code_version"],
                "computed": sw["computed"], "cached": sw["cached"],
                "sweep_seconds": sw["seconds"],
                "runs": {i: {k: recs[i].get(k) for k in ("dofs", "seconds", "load_steps",
                                                         "newton_iterations", "max_overlap",
                                                         "overlap_valid", "contact")}
                         for i in by_id}},
        "fem_loadcell": {k: lc[k] for k in ("levels", "k_module", "k_membrane",
                                            "k_membrane_initial")},
        "fem_discretisation_error": disc,
        "reference_uncertainty": unc,
        "plane_strain_check": embedded_plane_strain(committed.plane_strain,
                                                    committed.plane_strain_hash),
        "calibrated_parameters": {
            "k_membrane": km_fem,
            "k_membrane_source": ("FEM membrane pull (the start of the fit)"
                                  if params.module.pneumatic else
                                  "FEM membrane pull (fixed, not fitted)"),
            "fitted": list(fitted), "fitted_quantities": list(QUANTITIES_FITTED),
            "fit_weights": dict(FIT_WEIGHTS),
            "fit_weights_note": "each quantity's error divided by its reference RMS over the "
                                "calibration set (geometry by the RMS inflation r - r_min), "
                                "then multiplied by its weight",
            "fitted_on": "each fold's calibration configurations only",
            "method": ("Nelder-Mead on cold solves in log k_membrane, log "
                       "membrane_rest_length (calibrate.calibrate)" if params.module.pneumatic
                       else "Nelder-Mead on cold solves, k_membrane <= k_internal_min <= "
                            "k_internal_max (calibrate.calibrate)"),
            "at_floor": {f["withheld_family"]: f["calibrated_parameters"]["at_floor"]
                         for f in fold_recs},
            "per_fold": {f["withheld_family"]: {k: f["calibrated_parameters"][k]
                                                for k in fitted} for f in fold_recs},
            # how far each parameter can move, the others re-fitted, within 1 % of the cost
            "profile_factor": {f["withheld_family"]: f["calibrated_parameters"]["profile_factor"]
                               for f in fold_recs},
            "undetermined": sorted({k for f in fold_recs
                                    for k in f["calibrated_parameters"]["undetermined"]}),
            "undetermined_rule": f"the cost stays within {PROFILE_RISE:.0%} while the "
                                 f"parameter moves by more than x{UNDETERMINED_FACTOR:g} "
                                 "(calibrate.profile_factors)"},
        "uncalibrated_parameters": {
            "defaults": {"k_membrane": params.module.k_membrane,
                         **{k: getattr(params.module, k) for k in fitted}},
            "loadcell": lc_theta},
        "folds": fold_recs,
        # folds whose fits came from the fit cache (run(fit_cache)); the rest were fitted now
        "fold_fits_cached": [fd.withheld_family for fd, o in zip(fds, old) if o is not None],
        "bound": {"withheld": withheld, "withheld_pooled": pooled,
                  "uncalibrated": uncal, "uncalibrated_loadcell": uncal_lc},
        "output_error_by_A": by_A,
        "output_headline": headline,
        "by_level": by_level, "by_level_difference": by_diff,
        "largest_sources": largest_sources(held_q, ref_held, hctx),
        "largest_sources_note": "ranked on the withheld sensors of every fold (each under its "
                                "fold's calibrated model); each fold chose its extension from "
                                "its own calibration-set ranking (folds[].largest_sources_"
                                "calibration)",
        "extension": {"name": chosen[0] if len(chosen) == 1 else "per fold: " + ", ".join(chosen),
                      "per_fold": {f["withheld_family"]: f["extension"]["name"]
                                   for f in fold_recs},
                      "withheld_before": strip(pooled), "withheld_after": strip(ext_pooled),
                      "rms_change": {q: (ext_pooled[q]["rms"] / pooled[q]["rms"] - 1)
                                     if pooled[q]["rms"] else None for q in qs}},
        "renders": {"worst": worst, "typical": typical},
        "seconds": time.perf_counter() - t0,
    }
    arrays = {"err_map": err_map, "recs": recs, "nets": nets, "by_id": by_id,
              "fields": sw["fields"], "held_q": held_q, "ref_held": ref_held,
              "held_ids": held_ids, "ctx": ctx, "params_of": params_of,
              "fold_of": {i: f["withheld_family"] for f in fold_recs
                          for i in f["withheld_configs"]}}
    return ComparisonResult(record=res, arrays=arrays)
