"""Which reading of the paper's simulator can make its own statements hold (Sec. IV-C, V-B)?

The paper's model leaves free: the compression reading of Eq. (1) (``vector`` as written,
``magnitude``, ``squeeze``), the weighting sigma, A in [0, 3], k_membrane, k_internal_min/max
(with k_m < k_i, Fig. 2e), membrane_rest_length, the sleeve's stiffness and rest perimeter, and
the ``bent`` convention. Statements scored (each a number and a verdict; thresholds fixed here):

(a) the facing sensor rises after the inflation event and falls after the deflation event
    (event excess vs its own pre-event line), and ends below rest (mean over the protocol's
    last 5 s < mean over its first 5 s);
(b) the listener's average rises during inflation and falls after deflation;
(c) every other sensor's inflation excess < 10 % of the facing one's;
(d) deflate / inflate excess ratio = -2.6 +- 10 % (paper: +12.7 / -33);
(e) the communication run's final mean strain = 7.8 +- 10 % in units where the inflation
    excess is 12.7 (pins the force scale);
(f) the proprioceptive law halves the disagreement in fewer iterations than communication;
(g) A = 1.3 and linear weighting, as the paper chose.

The mechanics does not depend on the [sensor] table, so each mechanical point is simulated once
and every (compression, weighting, A) is evaluated on the same equilibria: output = |stretch|
+ A c with both parts independent of A. (e) and (f) need the consensus runs, whose dynamics do
depend on the sensor reading; they are run only for the best points.
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from spring_model.events import event_excess
from spring_model.params import COMPRESSIONS, WEIGHTINGS, Params

OTHERS_FRACTION = 0.10
PAPER_RATIO, RATIO_TOL = -33.0 / 12.7, 0.10
PAPER_EPS_STAR, PAPER_INFLATE, EPS_TOL = 7.8, 12.7, 0.10
PAPER_A = 1.3
A_GRID = tuple(round(0.1 * k, 10) for k in range(31))      # 0, 0.1, ..., 3.0
REST_SECONDS = 5.0
SEED = 20261216
# Mechanical design space (the defaults in brackets); log-uniform where marked.
SPACE = {
    "k_membrane": (0.3, 3.0, "log"),               # [N/mm] (1.0)
    "k_internal_min_over_k_membrane": (1.05, 8.0, "log"),   # k_m < k_i (Fig. 2e) (3.0)
    "k_internal_max_over_min": (1.0, 3.0, "lin"),  # k_i rises with level (2.0)
    "membrane_rest_length": (22.0, 32.0, "lin"),   # [mm] (27 = r_min)
    "sleeve_stiffness": (0.1, 3.0, "log"),         # [N/mm] (0.5)
    "sleeve_rest_factor": (0.9, 1.1, "lin"),       # rest perimeter / the initial lattice's (1)
}
STATEMENTS = ("a", "b", "c", "d", "e", "f", "g")


def sample_space(n: int, seed: int = SEED) -> list[dict]:
    """n seeded Latin-hypercube points of SPACE."""
    from scipy.stats import qmc
    u = qmc.LatinHypercube(d=len(SPACE), seed=seed).random(n)
    pts = []
    for row in u:
        p = {}
        for (name, (lo, hi, kind)), v in zip(SPACE.items(), row):
            p[name] = float(lo * (hi / lo) ** v if kind == "log" else lo + v * (hi - lo))
        pts.append(p)
    return pts


def point_params(base: Params, point: dict, sleeve_perimeter0: float) -> Params:
    """The parameter set of a design point (``sleeve_perimeter0``: the default sleeve's rest
    perimeter on the initial lattice [mm])."""
    km = point["k_membrane"]
    kmin = km * point["k_internal_min_over_k_membrane"]
    return base.replace(
        module={"k_membrane": km, "k_internal_min": kmin,
                "k_internal_max": kmin * point["k_internal_max_over_min"],
                "membrane_rest_length": point["membrane_rest_length"]},
        sleeve={"stiffness": point["sleeve_stiffness"],
                "rest_perimeter": point["sleeve_rest_factor"] * sleeve_perimeter0})


def sleeve_rest_perimeter(protocol, params) -> float:
    """The default sleeve's rest perimeter [mm] (at rest on the protocol's initial lattice)."""
    from spring_model.network import SLEEVE, network_for
    lay = protocol.build_layout()
    net = network_for(lay, params.replace(sleeve={"rest_perimeter": 0.0}),
                      protocol.levels(lay, params), sleeve=True)
    return float(net.rest_fixed[net.kind == SLEEVE].sum())


def score_traces(t, stretch, comp, A_values, inflate, deflate, facing) -> dict:
    """Statements (a)-(d) for output = stretch + A comp at every A: arrays over A."""
    A = np.asarray(A_values, dtype=float)
    rest, end = t <= REST_SECONDS + 1e-9, t >= t[-1] - REST_SECONDS - 1e-9
    ex = {}
    for name, ev in (("inf", inflate), ("def", deflate)):
        es = event_excess(t, stretch, ev.time_s, ev.window_end_s).excess      # (6,)
        ec = event_excess(t, comp, ev.time_s, ev.window_end_s).excess
        ex[name] = es[None, :] + A[:, None] * ec[None, :]                     # (nA, 6)
    face_inf, face_def = ex["inf"][:, facing], ex["def"][:, facing]
    face_end = (stretch[end, facing].mean() + A * comp[end, facing].mean()
                - stretch[rest, facing].mean() - A * comp[rest, facing].mean())
    avg_inf, avg_def = ex["inf"].mean(axis=1), ex["def"].mean(axis=1)
    others = [j for j in range(6) if j != facing]
    with np.errstate(divide="ignore", invalid="ignore"):
        worst = np.where(face_inf > 0, ex["inf"][:, others].max(axis=1) / face_inf, np.inf)
        ratio = np.where(avg_inf != 0, avg_def / avg_inf, np.nan)
    a = (face_inf > 0) & (face_def < 0) & (face_end < 0)
    b = (avg_inf > 0) & (avg_def < 0)
    c = (face_inf > 0) & (worst < OTHERS_FRACTION)
    d = np.abs(ratio - PAPER_RATIO) <= RATIO_TOL * abs(PAPER_RATIO)
    return {"facing_inflate": face_inf, "facing_deflate": face_def, "facing_end_minus_rest":
            face_end, "average_inflate": avg_inf, "average_deflate": avg_def,
            "worst_other_over_facing": worst, "ratio": ratio, "a": a, "b": b, "c": c, "d": d}


@dataclass(frozen=True)
class PointResult:
    """One mechanical point: scores[(compression, weighting)] = score_traces(...) over A_GRID."""
    point: dict
    scores: dict
    seconds: float


def evaluate_point(point: dict | None, base: Params, protocol, perimeter0: float) -> PointResult:
    """Simulate the protocol once at ``point`` (None: the base parameters) and score every
    reading on it."""
    from spring_model.protocol import run_protocol
    from spring_model.listener import active_and_facing, listener_parts
    t0 = time.perf_counter()
    params = base if point is None else point_params(base, point, perimeter0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        net, _, log = run_protocol(protocol, params, sensors=False)   # parts below
    _, facing = active_and_facing(protocol, net)
    ev = {e.name: e for e in protocol.events}
    st, cp = listener_parts(net, log, params, protocol.listener)
    scores = {(c, w): score_traces(log.time, st[w], cp[c], A_GRID, ev["inflate"], ev["deflate"],
                                   facing)
              for c in COMPRESSIONS for w in WEIGHTINGS}
    return PointResult(point=point or {}, scores=scores, seconds=time.perf_counter() - t0)


def paper_choice_margin(r: PointResult, compression: str) -> tuple[int, float]:
    """Rank of a point for (a)-(c) at (g) (linear, A = 1.3): statements met, then how close
    the failing ones are (sum of their normalised shortfalls; larger is better)."""
    s = r.scores[(compression, "linear")]
    k = A_GRID.index(PAPER_A)
    met = int(s["a"][k]) + int(s["b"][k]) + int(s["c"][k])
    ref = max(abs(s["facing_inflate"][k]), 1e-9)
    short = (min(s["facing_inflate"][k], 0) + min(-s["facing_deflate"][k], 0)
             + min(-s["facing_end_minus_rest"][k], 0) + min(s["average_inflate"][k], 0)
             + min(-s["average_deflate"][k], 0)) / ref
    short += -max(s["worst_other_over_facing"][k] - OTHERS_FRACTION, 0) \
        if np.isfinite(s["worst_other_over_facing"][k]) else -10.0
    return met, float(short)


def consensus_statements(params: Params, *, bent: str = "ours", max_iterations: int = 3000,
                         inflate_excess: float) -> dict:
    """(e) and (f) for a full parameter set on the 19 x 11 sheet. ``bent``: "ours" (row i at
    (i+1)/11) or "paper" (row i at level i/11)."""
    from spring_model.consensus import iterations_to_fraction, run_consensus
    from spring_model.layout import bent_levels, sheet
    from spring_model.network import network_for
    from spring_model.solvers import FastSolver
    from spring_model.equilibrium import solve_equilibrium
    lay = sheet(19, 11)
    s0 = bent_levels(lay) if bent == "ours" else lay.rows / lay.n_rows
    net = network_for(lay, params, s0)
    ws = FastSolver(net)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        x = solve_equilibrium(net, s0, params, workspace=ws).x
        comm = run_consensus(net, params, s0, "communication", x0=x, workspace=ws,
                             max_iterations=max_iterations, catch_failures=True)
        eps_star = float(comm.mean_strain[-1])
        prop = run_consensus(net, params, s0, "proprioceptive", eps_star=eps_star, x0=x,
                             workspace=ws, max_iterations=max_iterations, catch_failures=True)
    scale = PAPER_INFLATE / inflate_excess if inflate_excess > 0 else float("nan")
    e_val = eps_star * scale
    hc = iterations_to_fraction(comm.disagreement, 0.5)
    hp = iterations_to_fraction(prop.disagreement, 0.5)
    return {"bent": bent, "eps_star_sim_units": eps_star, "scale_to_paper_units": scale,
            "eps_star_paper_units": e_val,
            "e": bool(np.isfinite(e_val) and abs(e_val - PAPER_EPS_STAR)
                      <= EPS_TOL * PAPER_EPS_STAR),
            "iterations_to_half": {"communication": hc, "proprioceptive": hp},
            "f": bool(hp is not None and (hc is None or hp < hc)),
            "stop_reasons": {"communication": comm.stop_reason,
                             "proprioceptive": prop.stop_reason}}


def mechanism(base: Params, point: dict | None, protocol, perimeter0: float) -> dict:
    """The listener's sensors over the protocol at ``point`` (None: the base parameters), split
    into Eq. (1)'s parts: |stretch| (linear weighting) and the compression part at A = 1 of
    every reading, for the facing sensor and as the mean of the other five. Shows why a
    statement fails (e.g. the stretch part ending above rest after the neighbour deflates)."""
    from spring_model.protocol import run_protocol
    from spring_model.listener import active_and_facing, listener_parts
    params = base if point is None else point_params(base, point, perimeter0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        net, _, log = run_protocol(protocol, params, sensors=False)   # parts below
    active, facing = active_and_facing(protocol, net)
    st, cp = listener_parts(net, log, params, protocol.listener)
    others = [j for j in range(6) if j != facing]
    split = lambda a: {"facing": a[:, facing].tolist(), "others_mean": a[:, others].mean(1).tolist()}
    return {"point": point or {}, "time": log.time.tolist(), "facing_sensor": facing,
            "active_level": log.levels[:, active].tolist(), "stretch_linear": split(st["linear"]),
            "compression_at_A1": {c: split(cp[c]) for c in COMPRESSIONS}}


def mechanisms(base: Params, best: dict) -> dict:
    """``mechanism`` at the base parameters and at each reading's best point."""
    from spring_model.protocol import load_protocol
    protocol = load_protocol("validation7")
    perimeter0 = sleeve_rest_perimeter(protocol, base)
    out = {"default": mechanism(base, None, protocol, perimeter0)}
    for c, entry in best.items():
        out[f"best_{c}"] = mechanism(base, entry["point"] or None, protocol, perimeter0)
    return out


@dataclass(frozen=True)
class PaperCheck:
    """The study's record (``to_json`` gives paper_check.json)."""
    design: dict
    counts: dict
    best: dict
    default: dict
    verdicts: dict
    seconds: float
    points: list = field(repr=False)
    mechanism: dict = field(default_factory=dict, repr=False)

    def to_dict(self) -> dict:
        return _finite({"design": self.design, "counts": self.counts, "best": self.best,
                        "default": self.default, "verdicts": self.verdicts,
                        "seconds": self.seconds, "points": self.points,
                        "mechanism": self.mechanism})

    @classmethod
    def from_dict(cls, d: dict) -> "PaperCheck":
        return cls(design=d["design"], counts=d["counts"], best=d["best"], default=d["default"],
                   verdicts=d["verdicts"], seconds=d["seconds"], points=d["points"],
                   mechanism=d.get("mechanism", {}))

    def to_json(self) -> str:
        import json
        return json.dumps(self.to_dict(), indent=1) + "\n"


def _finite(o):
    """Non-finite floats -> None (JSON has no NaN), recursively."""
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    if isinstance(o, (float, np.floating)):
        return float(o) if np.isfinite(o) else None
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.bool_):
        return bool(o)
    return o


def _at_g(r: PointResult, compression: str) -> dict:
    """The numbers and verdicts of (a)-(d) at the paper's choice (g): linear, A = 1.3."""
    s = r.scores[(compression, "linear")]
    k = A_GRID.index(PAPER_A)
    out = {}
    for key, v in s.items():
        x = v[k] if np.ndim(v) else v
        out[key] = bool(x) if key in "abcd" else (float(x) if np.isfinite(x) else None)
    return out


def _counts(results: list[PointResult]) -> dict:
    """Per mode: how many points meet each statement and each combination, at (g) and for
    any weighting and A."""
    k = A_GRID.index(PAPER_A)
    out = {}
    for c in COMPRESSIONS:
        at_g = {n: np.array([r.scores[(c, "linear")][n][k] for r in results]) for n in "abcd"}
        anyw = {n: np.array([np.stack([r.scores[(c, w)][n] for w in WEIGHTINGS]) for r in results])
                for n in "abcd"}                                   # (P, W, nA)
        combos = {"a": "a", "b": "b", "c": "c", "d": "d", "a+b": "ab", "a+c": "ac",
                  "b+c": "bc", "a+b+c": "abc", "a+b+c+d": "abcd"}
        out[c] = {
            "points": len(results),
            "at_paper_choice": {name: int(np.all([at_g[x] for x in keys], axis=0).sum())
                                for name, keys in combos.items()},
            "any_weighting_and_A": {name: int(np.any(np.all([anyw[x] for x in keys], axis=0),
                                                     axis=(1, 2)).sum())
                                    for name, keys in combos.items()},
        }
    return out


def _refine(best: PointResult, compression: str, base, protocol, perimeter0, n: int, seed: int,
            progress) -> list[PointResult]:
    """Seeded local search around ``best``: steps of shrinking size in the unit cube of SPACE,
    kept when the (statements met, margin) rank improves."""
    rng = np.random.default_rng(seed)
    names = list(SPACE)

    def to_u(p):
        u = []
        for nm in names:
            lo, hi, kind = SPACE[nm]
            u.append(np.log(p[nm] / lo) / np.log(hi / lo) if kind == "log"
                     else (p[nm] - lo) / (hi - lo))
        return np.array(u)

    def from_u(u):
        p = {}
        for nm, v in zip(names, np.clip(u, 0, 1)):
            lo, hi, kind = SPACE[nm]
            p[nm] = float(lo * (hi / lo) ** v if kind == "log" else lo + v * (hi - lo))
        return p
    cur, cur_rank, tried = best, paper_choice_margin(best, compression), []
    step = 0.15
    for i in range(n):
        cand = evaluate_point(from_u(to_u(cur.point) + step * rng.standard_normal(len(names))),
                              base, protocol, perimeter0)
        tried.append(cand)
        rank = paper_choice_margin(cand, compression)
        if rank > cur_rank:
            cur, cur_rank = cand, rank
        else:
            step *= 0.85
        if progress:
            progress(f"paper-check refine {compression}", i + 1, n,
                     f"best meets {cur_rank[0]}/3 of (a)-(c), margin {cur_rank[1]:+.3f}")
    return tried


def run_paper_check(base: Params, *, n_points: int = 300, n_refine: int = 20, seed: int = SEED,
                    consensus: bool = True, progress=None) -> PaperCheck:
    """The study: ``n_points`` seeded Latin-hypercube points, local refinement of the best point
    of every compression mode, consensus statements (e), (f) for those bests under both bent
    conventions. ``progress``: optional callback ``progress(stage, done, total, note)``."""
    from spring_model.protocol import load_protocol
    t0 = time.perf_counter()
    protocol = load_protocol("validation7")
    perimeter0 = sleeve_rest_perimeter(protocol, base)
    say = progress or (lambda *a, **k: None)
    default = evaluate_point(None, base, protocol, perimeter0)
    results = []
    for i, pt in enumerate(sample_space(n_points, seed)):
        results.append(evaluate_point(pt, base, protocol, perimeter0))
        say("paper-check design", i + 1, n_points, f"{results[-1].seconds:.1f} s per point")
    best = {}
    for c in COMPRESSIONS:
        top = max(results, key=lambda r: paper_choice_margin(r, c))
        tried = _refine(top, c, base, protocol, perimeter0, n_refine, seed + 1, say)
        results.extend(tried)
        top = max(results, key=lambda r: paper_choice_margin(r, c))
        met, margin = paper_choice_margin(top, c)
        entry = {"point": top.point, "meets_of_a_to_c": met, "margin": margin,
                 "at_paper_choice": _at_g(top, c)}
        if consensus:
            params = point_params(base, top.point, perimeter0).replace(
                sensor={"compression": c, "weighting": "linear", "A": PAPER_A})
            inf = entry["at_paper_choice"]["average_inflate"] or 0.0
            entry["consensus"] = [consensus_statements(params, bent=b, inflate_excess=inf)
                                  for b in ("ours", "paper")]
            say("paper-check consensus", None, None, f"best {c} point: both laws, both bents")
        best[c] = entry
    counts = _counts(results)
    dflt = {c: _at_g(default, c) for c in COMPRESSIONS}
    verdicts = {c: {"a_b_c_at_paper_choice": counts[c]["at_paper_choice"]["a+b+c"] > 0,
                    "a_b_c_d_at_paper_choice": counts[c]["at_paper_choice"]["a+b+c+d"] > 0,
                    "a_b_c_any_weighting_and_A": counts[c]["any_weighting_and_A"]["a+b+c"] > 0}
                for c in COMPRESSIONS}
    pts = [{"point": r.point, **{c: _at_g(r, c) for c in COMPRESSIONS}} for r in results]
    design = {"space": {k: list(v) for k, v in SPACE.items()}, "n_points": n_points,
              "n_refine_per_mode": n_refine, "seed": seed, "A_grid": list(A_GRID),
              "paper_choice": {"weighting": "linear", "A": PAPER_A},
              "thresholds": {"others_fraction": OTHERS_FRACTION, "ratio": PAPER_RATIO,
                             "ratio_tolerance": RATIO_TOL, "eps_star": PAPER_EPS_STAR,
                             "eps_star_tolerance": EPS_TOL, "rest_seconds": REST_SECONDS},
              "sleeve_rest_perimeter_default_mm": perimeter0}
    say("paper-check mechanism", None, None, "the listener's parts at the default and best points")
    mech = mechanisms(base, best)
    return PaperCheck(design=design, counts=counts, best=best, default=dflt, verdicts=verdicts,
                      seconds=time.perf_counter() - t0, points=pts, mechanism=mech)
