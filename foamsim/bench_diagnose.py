"""Blind-identification benchmark of ``foamsim diagnose`` on the SYNTHETIC surrogate.

    .venv/bin/python -m foamsim.bench_diagnose --seeds 5 --null-sets 50 --out bench/

For every noise condition and every truth (``none`` and each single effect) ``--seeds``
surrogate data sets (3 trials each, seeded) are diagnosed without being told the truth; a
diagnosis is correct when its selected set equals the truth exactly. Effect-free sets are
topped up to ``--null-sets`` over the noise conditions for the false-positive count.
Composite truths (transient + leak + drift) and misspecified truths (a linear drift; a
leak rate growing with the square of the level) are run as extra rows. Prints the confusion
table and writes bench_diagnose.json and confusion.png into --out. Not run by the tests
(minutes on 2 cores). The data sets run as Dask tasks: ``--workers`` local process workers
(default 2), or ``--scheduler ADDRESS`` for a running cluster; each set is seeded on its own,
so the result does not depend on the number of workers or the order they finish in.

``--bed wrong-base`` (test bed (a) of docs/diagnosis.md): ``--sets`` data sets (plan ``WRONG_BASE_PLAN``
for 40: each single effect 4 times, 4 composites of 2-3 effects, 12 effect-free; in a fixed
shuffled order, so a shorter run still mixes them), seed = --first-seed + set index, the
simulator's parameters drawn off the defaults (``SurrogateSpec.draw_params``), noise sd
U(0.5, 2) % of R0, white on even set indices and AR(1) rho 0.9 on odd ones, 3 trials; the
diagnosis runs with its defaults (refit on). Resumable: each finished set is a line of
--out/rows.jsonl, skipped when the run is started again. Scores (definitions fixed before
the run): effect set named exactly; effect-free clean (no effect named); compression reading
identified; base mismatch localised (sets whose compression reading was changed: the
diagnosis's location of the base mismatch, ``gaps.base_mismatch`` (the refitted base, with
the structural term when accepted, minus the parameter file's simulation at its best global
scale: the generator's definition applied to the diagnosed base), or the structural finding
when neither a parameter nor the structural term was accepted, equals the generator's
``base_mismatch.where``, class and window); seconds per set; crashes. Writes wrong_base.json and prints the
table.

``--bed fem-base`` (test bed (b) of docs/diagnosis.md): the same plan, noise and scores, on logs whose
base is the FEM reference run along the protocol (``SurrogateSpec.fem_base``,
comparisons/fem_driven.py; its 9 FEM states from the shared result cache, computed first
when missing, ~20-40 min). Localised: the diagnosis's structural remainder (class, window)
equals the generator's ``base_mismatch.where`` (the largest residual after the best refit
of the spring model to the effect-free FEM traces), scored on every set. Writes
fem_base.json.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from spring_model.params import load_params
from spring_model.protocol import load_protocol

from comparisons.diagnose import RULES, diagnose
from comparisons.effects import NAMES
from comparisons.logs import parse_logs
from comparisons.surrogate import SurrogateSpec, make_surrogate
from comparisons.tasks import cluster, map_tasks

# (name, white sd, AR(1) sd, rho) [% of R0]
CONDITIONS = (("white 0.5", 0.5, 0.0, 0.9), ("white 2.0", 2.0, 0.0, 0.9),
              ("AR1 rho 0.9 sd 1.0 + white 0.2", 0.2, 1.0, 0.9),
              ("AR1 rho 0.9 sd 2.0 + white 0.2", 0.2, 2.0, 0.9))
EXTRA = (("composite transient+leak+drift", ("transient", "leak", "drift"), {}),
         ("misspecified linear drift", ("drift",), {"drift_form": "linear"}),
         ("misspecified leak s^2", ("leak",), {"leak_exponent": 2.0}))


def _label(sel):
    return "none" if not sel else "+".join(sorted(sel, key=NAMES.index))


def run_one(protocol, params, effects, seed, cond, **kw):
    _, w, ar, rho = cond
    text, truth = make_surrogate(protocol, params, SurrogateSpec(
        effects=effects, seed=seed, noise=w, ar_noise=ar, ar_rho=rho, **kw))
    t0 = time.perf_counter()
    rec = diagnose(parse_logs(text, 7), protocol, params).record
    return {"truth": _label(effects), "predicted": _label(rec.selected_effects),
            "seed": seed, "condition": cond[0], "seconds": time.perf_counter() - t0,
            "shapley": {e: rec.effects[e].shapley for e in rec.selected_effects},
            "heldout_rms": [rec.heldout.base_rms, rec.heldout.final_rms],
            "noise_floor": rec.noise_floor.rms_pct_of_R0, "extra": kw}


WRONG_BASE_COMPOSITES = (("transient", "leak"), ("drift", "gain"),
                         ("leak", "relaxation", "transient"), ("drift", "hysteresis"))


def wrong_base_plan(n_sets: int, first_seed: int) -> list:
    """[(set index, seed, effects, white sd, AR(1) sd)] of bed (a) (module docstring)."""
    truths = ([(e,) for e in NAMES for _ in range(4)] + list(WRONG_BASE_COMPOSITES)
              + [()] * 12)
    order = np.random.default_rng(15).permutation(len(truths))
    plan = []
    for i in range(n_sets):
        eff = truths[order[i % len(truths)]]
        sd = float(np.random.default_rng([first_seed + i, 99]).uniform(0.5, 2.0))
        plan.append((i, first_seed + i, tuple(eff), sd if i % 2 == 0 else 0.0,
                     0.0 if i % 2 == 0 else sd))
    return plan


def _wrong_base_task(i, seed, effects, white, ar, fem_base=False, cache_dir=None):
    """One set of bed (a) (or (b) with ``fem_base``), as a Dask task (its own default
    parameters and protocol)."""
    return run_wrong_base_one(load_protocol("validation7"), load_params(None), i, seed,
                              effects, white, ar, fem_base=fem_base, cache_dir=cache_dir)


def _synthetic_task(effects, seed, cond, kw):
    return run_one(load_protocol("validation7"), load_params(None), effects, seed, cond, **kw)


def run_wrong_base_one(protocol, params, i, seed, effects, white, ar, fem_base=False,
                       cache_dir=None):
    row = {"set": i, "seed": seed, "truth": _label(effects), "noise_white_pct": white,
           "noise_ar1_pct": ar}
    try:
        t0 = time.perf_counter()
        text, truth = make_surrogate(protocol, params, SurrogateSpec(
            effects=effects, seed=seed, noise=white, ar_noise=ar, ar_rho=0.9,
            draw_params=not fem_base, fem_base=fem_base),
            fem_options={"cache_dir": cache_dir, "workers": 1})
        row["generate_seconds"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        rec = diagnose(parse_logs(text, 7), protocol, params).record
        row["seconds"] = time.perf_counter() - t0
    except Exception as e:             # a crash is a result of the benchmark
        row.update({"crash": f"{type(e).__name__}: {e}"})
        return row
    b, bm = truth["base_params"], truth["base_mismatch"]
    rp, st, gp = rec.refitted_parameters, rec.structural, rec.gaps
    if fem_base:                       # the truth is the remainder after the best refit
        b = {"factors": None, "compression": None, "compression_changed": True,
             "membrane_rest_length_factor": None}
        loc = (st["class"], st["window"], "structural")
    elif gp.base_mismatch["changed"]:
        where = gp.base_mismatch
        loc = (where["class"], where["window"], "base_mismatch")
    else:
        loc = (st["class"], st["window"], "structural")
    row.update({
        "crash": None, "predicted": _label(rec.selected_effects),
        "exact": _label(rec.selected_effects) == _label(effects),
        "exact_or_class": class_right(tuple(effects), tuple(rec.selected_effects),
                                      rec.identifiability.get("classes", [])),
        "not_separable": rec.not_separable,
        "refitted": rp.selected, "refit_summary": rp.summary,
        "true_factors": b["factors"], "true_compression": b["compression"],
        "compression_changed": b["compression_changed"],
        "true_rest_length_factor": b["membrane_rest_length_factor"],
        "chosen_compression": rec.final_fit.compression,
        "structural": {k: st[k] for k in ("finding", "present", "class", "window",
                                          "unexplained_rms_pct_of_R0", "present_by")},
        "structure_accepted": gp.structural.term_accepted,
        "parameters_where": ([gp.parameters.where["class"], gp.parameters.where["window"]]
                             if gp.parameters.where else None),
        "truth_where": [bm["where"]["class"], bm["where"]["window"]],
        "truth_mismatch_rms": bm["overall_rms_pct_of_R0"],
        "diagnosed_where": list(loc),
        "localised": [loc[0], loc[1]] == [bm["where"]["class"], bm["where"]["window"]],
        "heldout_rms": [rec.heldout.base_rms, rec.heldout.final_rms],
        "noise_floor": rec.noise_floor.rms_pct_of_R0,
        "linearisation_rms": rp.linearisation_check["rms_pct_of_R0"],
        "non_finite_replaced": len(rec.non_finite_replaced),
        "selection": _selection_steps(rec)})
    if fem_base:
        row.update({"fem_refit": bm["refit"], "true_compression": bm["refit"]["compression"]})
    return row


CLASS_THRESHOLD = 0.99    # a class member is >= 99 % absorbed (or below detection)


def class_right(truth: tuple, named: tuple, classes: list) -> bool:
    """The class-aware score of one set (fixed before any scored run; docs/diagnosis.md,
    "Scoring with classes"). ``classes``: the diagnosis's ``identifiability.classes``
    records. Right when
    (a) every true effect not named lies in a reported class;
    (b) every named effect that is not true lies in a reported class;
    (c) every class used in (a) or (b) is no larger than needed: each of its absorbers,
        left out, leaves the member separable (``separable_without`` true: some signature
        then below CLASS_THRESHOLD absorbed and detectable).
    A class not reported gives no credit; with no class used the score is the exact one."""
    def minimal(c):
        return all(c["separable_without"][a] for a in c["absorbers"])

    def covered(e):
        return any(e in c["members"] and minimal(c) for c in classes)
    t, n = set(truth), set(named)
    return all(covered(e) for e in t - n) and all(covered(e) for e in n - t)


def _selection_steps(rec) -> list:
    """The forward selection in short, to see why a candidate was left out: per step the
    given set, its gap, what was added, and per candidate its mean held-out MSE reduction
    [(% of R0)^2], z and the rules it failed."""
    return [{"given": st["given"], "gap": st["gap"], "added": st["added"],
             "candidates": {e: {"reduction": c["mean_reduction"], "z": c["z"],
                                "failed": [k for k in RULES if not c[k]]}
                            for e, c in st["candidates"].items()}}
            for st in rec.forward_selection]


def summarise_wrong_base(rows) -> dict:
    ok = [r for r in rows if not r.get("crash")]
    free = [r for r in ok if r["truth"] == "none"]
    changed = [r for r in ok if r["compression_changed"]]
    secs = [r["seconds"] for r in ok]

    def pct(a, n):
        return {"count": a, "of": n, "pct": (100.0 * a / n) if n else None}
    conf = {}
    for r in ok:
        conf.setdefault(r["truth"], {})
        conf[r["truth"]][r["predicted"]] = conf[r["truth"]].get(r["predicted"], 0) + 1
    return {
        "sets": len(rows), "crashes": len(rows) - len(ok),
        "effect_set_exact": pct(sum(r["exact"] for r in ok), len(ok)),
        "effect_set_exact_or_class": pct(sum(r.get("exact_or_class", r["exact"])
                                             for r in ok), len(ok)),
        "effect_set_exact_with_effects": pct(sum(r["exact"] for r in ok
                                                 if r["truth"] != "none"),
                                             sum(r["truth"] != "none" for r in ok)),
        "effect_free_clean": pct(sum(r["predicted"] == "none" for r in free), len(free)),
        "compression_identified": pct(sum(r["chosen_compression"] == r["true_compression"]
                                          for r in ok), len(ok)),
        "localised_compression_changed": pct(sum(r["localised"] for r in changed),
                                             len(changed)),
        "localised_class_only_compression_changed": pct(
            sum(r["diagnosed_where"][0] == r["truth_where"][0] for r in changed),
            len(changed)),
        "localised_all_sets": pct(sum(r["localised"] for r in ok), len(ok)),
        "structural_present": pct(sum(r["structural"]["present"] for r in ok), len(ok)),
        "seconds_per_set": ({"median": float(np.median(secs)), "max": float(np.max(secs)),
                             "first": secs[0]} if secs else None),
        "confusion": conf}


def main_wrong_base(a) -> int:
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    fem = a.bed == "fem-base"
    cache_dir = None
    if fem:                  # the FEM states first (cached), so the sets only read them
        from comparisons.bound.fem_sweep import default_cache_dir
        from comparisons.fem_driven import fem_path
        from comparisons.surrogate import UNRECORDED_SENSOR
        from .progress import Progress
        cache_dir = str(default_cache_dir())
        path = fem_path(load_protocol("validation7"), load_params(None),
                        [(0, j) for j in range(6) if j != UNRECORDED_SENSOR],
                        cache_dir=cache_dir, workers=a.workers, scheduler=a.scheduler,
                        progress=Progress())
        print(f"FEM base: {len(path['computed'])} states computed, {len(path['cached'])} "
              f"cached; interpolation check max {path['interpolation']['max_abs']:.3g} "
              f"({100 * path['interpolation']['max_relative_to_range']:.2g} % of the "
              "range)", file=sys.stderr, flush=True)
    rows_path = out / "rows.jsonl"
    done = {}
    if rows_path.exists():
        for ln in rows_path.read_text().splitlines():
            if ln.strip():
                r = json.loads(ln)
                done[r["set"]] = r
    jobs = {str(i): (i, seed, eff, white, ar, fem, cache_dir)
            for i, seed, eff, white, ar in wrong_base_plan(a.sets, a.first_seed)
            if i not in done and not (a.only and a.only not in eff)
            and (a.only_sets is None or i in a.only_sets)}

    def finished(name, ok, r):
        if not ok:                       # the task itself failed (e.g. its worker died)
            i, seed, eff = jobs[name][:3]
            r = {"set": i, "seed": seed, "truth": _label(eff), "crash": r}
        with rows_path.open("a") as f:
            f.write(json.dumps(r) + "\n")
        done[r["set"]] = r
        print(f"set {r['set']:3d} seed {r['seed']} {r['truth']:28s} -> "
              f"{r.get('predicted', 'CRASH'):28s} refit {r.get('refit_summary', '')} | "
              f"{r.get('structural', {}).get('finding', r.get('crash'))} | "
              f"{r.get('seconds', 0):.0f} s", file=sys.stderr, flush=True)
    if jobs:
        with cluster(a.workers, a.scheduler) as client:
            map_tasks(client, _wrong_base_task, jobs, on_done=finished)
    rows = [done[i] for i in sorted(done) if i < a.sets
            and (not a.only or a.only in done[i]["truth"].split("+"))]
    summary = summarise_wrong_base(rows)
    (out / ("fem_base.json" if fem else "wrong_base.json")).write_text(
        json.dumps({"summary": summary, "rows": rows}, indent=1))
    print(json.dumps({k: v for k, v in summary.items() if k != "confusion"}, indent=1))
    print("confusion (truth -> predicted):")
    for t, c in sorted(summary["confusion"].items()):
        print(f"  {t:28s} " + ", ".join(f"{k}: {v}" for k, v in sorted(c.items())))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench_diagnose", description=__doc__.split("\n")[0])
    ap.add_argument("--bed", default="synthetic",
                    choices=["synthetic", "wrong-base", "fem-base"],
                    help="synthetic: surrogate effects on the default simulator; wrong-base: "
                         "test bed (a), parameters drawn off the defaults; fem-base: test "
                         "bed (b), the FEM as the base (docs/diagnosis.md)")
    ap.add_argument("--sets", type=int, default=40, help="wrong-base: data sets")
    ap.add_argument("--only", default=None, metavar="EFFECT",
                    help="wrong-base: only the plan's sets whose truth contains EFFECT")
    ap.add_argument("--only-sets", default=None, metavar="I,J,...",
                    type=lambda t: {int(x) for x in t.split(",")},
                    help="wrong-base: only these set indices (e.g. to re-time them)")
    ap.add_argument("--seeds", type=int, default=5, help="data sets per truth and condition")
    ap.add_argument("--null-sets", type=int, default=50, help="effect-free sets in total")
    ap.add_argument("--extra-seeds", type=int, default=3)
    ap.add_argument("--first-seed", type=int, default=1000)
    ap.add_argument("--out", default="bench_diagnose")
    ap.add_argument("--workers", type=int, default=2,
                    help="process workers of the local Dask cluster (default 2)")
    ap.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="run the sets on this running Dask scheduler instead")
    a = ap.parse_args(argv)
    if a.workers < 1:
        ap.error(f"--workers {a.workers}: expected an integer >= 1")
    if a.bed in ("wrong-base", "fem-base"):
        return main_wrong_base(a)
    truths = [()] + [(e,) for e in NAMES]
    main_jobs, extra_jobs = [], []          # (effects, seed, condition, kw[, case])
    seed = a.first_seed
    for cond in CONDITIONS:
        for tr in truths:
            for _ in range(a.seeds):
                main_jobs.append((tr, seed, cond, {}))
                seed += 1
    n_null = sum(not j[0] for j in main_jobs)
    k = 0
    while n_null < a.null_sets:
        main_jobs.append(((), seed, CONDITIONS[k % len(CONDITIONS)], {}))
        seed += 1
        k += 1
        n_null += 1
    for name, eff, kw in EXTRA:
        for cond in (CONDITIONS[0], CONDITIONS[2]):
            for _ in range(a.extra_seeds):
                extra_jobs.append((eff, seed, cond, kw, name))
                seed += 1
    jobs = {str(j[1]): j[:4] for j in main_jobs + extra_jobs}

    def finished(name, ok, r):
        if not ok:
            raise RuntimeError(f"diagnosis benchmark: data set seed {name} failed: {r}")
        print(f"{r['condition']:32s} {r['truth']:12s} -> {r['predicted']:24s} "
              f"{r['seconds']:5.1f} s", file=sys.stderr, flush=True)
    with cluster(a.workers, a.scheduler) as client:
        res = map_tasks(client, _synthetic_task, jobs, on_done=finished)
    rows = [res[str(j[1])][1] for j in main_jobs]
    extra = [dict(res[str(j[1])][1], case=j[4]) for j in extra_jobs]
    labels = ["none", *NAMES]
    table = {}
    for cond in CONDITIONS:
        sub = [r for r in rows if r["condition"] == cond[0]]
        conf = {t: {} for t in labels}
        for r in sub:
            conf[r["truth"]][r["predicted"]] = conf[r["truth"]].get(r["predicted"], 0) + 1
        acc = {t: (conf[t].get(t, 0) / max(1, sum(conf[t].values()))) for t in labels}
        table[cond[0]] = {"confusion": conf, "accuracy": acc,
                          "overall": float(np.mean([r["truth"] == r["predicted"]
                                                    for r in sub]))}
    nulls = [r for r in rows if r["truth"] == "none"]
    fp = sum(r["predicted"] != "none" for r in nulls)
    secs = [r["seconds"] for r in rows + extra]
    summary = {"conditions": table, "false_positives": fp, "null_sets": len(nulls),
               "extra": extra, "rows": rows,
               "seconds": {"median": float(np.median(secs)), "max": float(np.max(secs))}}
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_diagnose.json").write_text(json.dumps(summary, indent=1))
    for cname, t in table.items():
        print(f"\n{cname}: overall {100 * t['overall']:.0f} % correct")
        print(f"  {'truth':12s} {'accuracy':>8s}  predictions")
        for tr in labels:
            c = t["confusion"][tr]
            print(f"  {tr:12s} {100 * t['accuracy'][tr]:7.0f}%  "
                  + ", ".join(f"{k}: {v}" for k, v in sorted(c.items())))
    print(f"\nfalse positives: {fp} of {len(nulls)} effect-free sets")
    for r in extra:
        print(f"{r['case']:34s} {r['condition']:32s} -> {r['predicted']:28s} shapley "
              + ", ".join(f"{k} {v:.3g}" for k, v in r["shapley"].items()))
    print(f"diagnosis seconds: median {summary['seconds']['median']:.1f}, "
          f"max {summary['seconds']['max']:.1f}")
    _plot(out / "confusion.png", table, labels)
    return 0


def _plot(path, table, labels):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    cols = labels + ["other"]
    fig, axes = plt.subplots(1, len(table), figsize=(5 * len(table), 4.5), dpi=100)
    for ax, (cname, t) in zip(np.atleast_1d(axes), table.items()):
        A = np.zeros((len(labels), len(cols)))
        for i, tr in enumerate(labels):
            for p, n in t["confusion"][tr].items():
                A[i, cols.index(p) if p in cols else len(cols) - 1] += n
        ax.imshow(A, cmap="Blues")
        for i in range(A.shape[0]):
            for j in range(A.shape[1]):
                if A[i, j]:
                    ax.text(j, i, int(A[i, j]), ha="center", va="center", fontsize=8)
        ax.set_xticks(range(len(cols)), cols, rotation=60, fontsize=7)
        ax.set_yticks(range(len(labels)), labels, fontsize=7)
        ax.set_xlabel("diagnosed")
        ax.set_ylabel("truth")
        ax.set_title(f"{cname}: {100 * t['overall']:.0f} %", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
