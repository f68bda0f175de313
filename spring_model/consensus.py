"""Strain consensus on a module sheet (paper Sec. V, Fig. 5) and past the paper.

Each iteration every module i updates its own inflation level

    s_i <- clip(s_i + alpha * sum_{j in N_i} g_ij, 0, 1)

and the collective is re-solved warm (one ``FastSolver`` workspace for the whole run). Two
feedback laws, with eps_i the module strain (mean of its six sensor outputs, Eq. 1):
- ``communication`` (Eq. 2): g_ij = eps_j - eps_i, so sum_j g_ij = -(L eps)_i with L the graph
  Laplacian of the contact graph; without clipping the sum of the levels is invariant.
- ``proprioceptive`` (Eq. 3): g_ij = eps* - eps_i, so sum_j g_ij = deg_i (eps* - eps_i); eps*
  is the final mean strain of the communication run (the paper's 7.8 is in its own units).
alpha is in level per sensor unit (the state is the level). A run stops when the
disagreement (standard deviation of eps over modules) falls below ``stop_fraction`` of its
initial value, or at ``max_iterations``. The experiment's two law runs stop at
``LAW_STOP_FRACTION`` (0.1 %), ten times below the claim's threshold (1 %), so that
"reaches consensus" is not true by construction; iterations to the threshold are reported.
"Non-monotonic" (Fig. 5c) means a sign change or a rise followed by a fall (or the reverse)
larger than the series' numerical noise, measured as its change when both laws are rerun at
gtol / 100.

Linear stability (past the paper): near a fixed point eps(s) ~ eps0 + J (s - s0) with J the
(M, M) Jacobian d eps / d s (central differences of warm solves), so the iteration matrix is
T = I - alpha K J, K = L (Eq. 2) or diag(deg) (Eq. 3). K J need not be symmetric; the step
converges iff the spectral radius of T (Eq. 2: without the trivial eigenvalue 1 of the
invariant level sum) is < 1, i.e. alpha < alpha_crit = min_k 2 Re(nu_k) / |nu_k|^2 over the
eigenvalues nu_k of K J (2 / nu_max when they are real). Bend measures: ``bend_metrics``.
Random numbers (sensor noise, choice of stuck modules) come only from seeded generators.
"""
from __future__ import annotations

import functools
import math
import time
import warnings
from dataclasses import dataclass

import numpy as np

from .errors import ConvergenceError, InputError
from .layout import bent_levels, check_levels
from .network import Network
from .records import to_json
from .sensors import sensor_output
from .solvers import FastSolver
from .equilibrium import solve_equilibrium

LAWS = ("communication", "proprioceptive")
STOP_FRACTION = 0.01          # sweep / robustness runs stop when disagreement < 1 % of initial
LAW_STOP_FRACTION = 0.001     # the two law runs stop at 0.1 %: independent of the 1 % claim
MAX_ITERATIONS = 5000
BEND_CLAIM_FRACTION = 0.1     # "straightens": |final bend| <= 0.1 |initial bend| ...
DISAGREEMENT_CLAIM_FRACTION = 0.01   # ... and final disagreement <= 0.01 x initial
BLOCK = 4                     # Fig. 5c: change in average strain every 4 iterations
NOISE_GTOL_FACTOR = 0.01      # the noise reruns solve to gtol x this
DIVERGE_FACTOR = 1.0          # sweep runs stop as diverged when disagreement > initial
ALPHA_SWEEP = (0.001, 0.002, 0.004, 0.006, 0.008, 0.009, 0.0095, 0.01, 0.0105, 0.011,
               0.0115, 0.012, 0.013, 0.015, 0.02)
NOISE_LEVELS = (0.1, 0.3, 1.0, 3.0)    # per-sensor white noise sd [sensor units]
STUCK_COUNTS = (1, 5, 20)
SEED = 20240501
SWEEP_MAX_ITERATIONS = 600   # the alpha sweep's runs from the bent start


# --------------------------------------------------------------------------- feedback laws
def contact_graph(layout):
    """nb (M, 6) neighbour ids (-1 none), mask (M, 6) bool, deg (M,) int."""
    nb = np.asarray(layout.neighbour)
    mask = nb >= 0
    return nb, mask, mask.sum(axis=1)


def laplacian(layout) -> np.ndarray:
    """Dense graph Laplacian L = D - Adj of the contact graph (M, M)."""
    nb, mask, deg = contact_graph(layout)
    L = np.diag(deg.astype(float))
    i, j = np.nonzero(mask)
    L[i, nb[i, j]] -= 1.0
    return L


def communication_feedback(eps, nb) -> np.ndarray:
    """Eq. (2) summed over neighbours: sum_j (eps_j - eps_i) (M,)."""
    mask = nb >= 0
    e_nb = eps[np.where(mask, nb, 0)]
    return np.where(mask, e_nb - eps[:, None], 0.0).sum(axis=1)


def proprioceptive_feedback(eps, nb, eps_star: float) -> np.ndarray:
    """Eq. (3) summed over neighbours: deg_i (eps* - eps_i) (M,)."""
    return (nb >= 0).sum(axis=1) * (eps_star - eps)


def feedback(law: str, eps, nb, eps_star=None) -> np.ndarray:
    if law == "communication":
        return communication_feedback(eps, nb)
    if law == "proprioceptive":
        if eps_star is None:
            raise InputError("proprioceptive law: eps_star missing; expected a reference strain")
        return proprioceptive_feedback(eps, nb, eps_star)
    raise InputError(f"law {law!r}: expected one of {', '.join(LAWS)}")


def consensus_step(levels, g, alpha: float, *, stuck=None, clip: bool = True) -> np.ndarray:
    """s + alpha g, clipped to [0, 1]; ``stuck`` (M,) bool modules keep their level."""
    s = levels + alpha * g
    if clip:
        s = np.clip(s, 0.0, 1.0)
    if stuck is not None:
        s = np.where(stuck, levels, s)
    return s


# --------------------------------------------------------------------------- bend measures
def _row_triples(rows):
    """Index arrays for the centre lines: consecutive (a, b, c) module triples in a row, the
    row of each triple, and the first / last segment (a, b) of every row with >= 3 modules."""
    return _row_triples_cached(np.asarray(rows, dtype=np.int64).tobytes())


@functools.lru_cache(maxsize=8)      # one entry per sheet shape in use; bounded
def _row_triples_cached(key: bytes):
    rows = np.frombuffer(key, dtype=np.int64)
    tri, trow, ends = [], [], []
    for r in range(int(rows.max()) + 1):
        ids = np.flatnonzero(rows == r)
        if len(ids) < 3:
            continue
        for k in range(len(ids) - 2):
            tri.append(ids[k:k + 3])
            trow.append(r)
        ends.append((ids[0], ids[1], ids[-2], ids[-1]))
    out = (np.array(tri, dtype=np.int64).reshape(-1, 3), np.array(trow, dtype=np.int64),
           np.array(ends, dtype=np.int64).reshape(-1, 4))
    for a in out:
        a.setflags(write=False)
    return out


def bend_metrics(x, network) -> dict:
    """Bend of a sheet (docs/experiments.md):

    bend_angle_deg : mean over rows of the total turning of the row's centre line (the sum of
        the signed turning angles between consecutive segments = the angle from its first
        segment to its last) [deg]; 0 for a straight sheet.
    mean_curvature : mean over rows of turning / arc length between the midpoints of the first
        and last segments [1/mm] (signed, CCW positive).
    row_chord_angle_deg : the angle between the least-squares straight lines through the first
        and the last row's centres [deg, 0..90]; concentric arcs have parallel chords, so this
        stays near 0 for an in-plane bend (reported, not used for claims).
    """
    rows = np.asarray(network.layout.rows)
    if (rows < 0).any():
        raise InputError(f"layout {network.layout.name} has no rows; expected a sheet")
    C = np.asarray(x)[network.centre]
    tri, trow, ends = _row_triples(rows)
    if not len(tri):
        return {"bend_angle_deg": 0.0, "mean_curvature": 0.0, "row_chord_angle_deg": float("nan")}
    u = C[tri[:, 1]] - C[tri[:, 0]]
    v = C[tri[:, 2]] - C[tri[:, 1]]
    th = np.arctan2(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0], (u * v).sum(axis=1))
    seglen = 0.5 * (np.linalg.norm(u, axis=1) + np.linalg.norm(v, axis=1))
    n = int(rows.max()) + 1
    used = np.unique(trow)
    turn = np.bincount(trow, th, minlength=n)[used]
    length = np.bincount(trow, seglen, minlength=n)[used]

    def direction(P):
        Q = P - P.mean(axis=0)
        return np.linalg.svd(Q, full_matrices=False)[2][0]

    first, last = C[rows == rows.min()], C[rows == rows.max()]
    chord = float("nan")
    if n >= 2 and len(first) >= 2 and len(last) >= 2:
        c = abs(float(direction(first) @ direction(last)))
        chord = math.degrees(math.acos(min(1.0, c)))
    return {"bend_angle_deg": math.degrees(float(turn.mean())),
            "mean_curvature": float((turn / length).mean()),
            "row_chord_angle_deg": chord}


# --------------------------------------------------------------------------- runs
RETRY_FACTOR = 5     # a warm solve that fails is retried once with 5x the Newton step cap


def _solve_with_retry(network, s, params, x0, ws, on_retry):
    """Warm solve; on ConvergenceError call ``on_retry()`` and retry once from the same start
    with RETRY_FACTOR x ``[solver] max_iterations`` (a snap-through near a bifurcation can
    need ~270 damped Newton steps where the default cap is 200)."""
    try:
        return solve_equilibrium(network, s, params, x0=x0, workspace=ws)
    except ConvergenceError:
        on_retry()
        more = params.replace(solver={"max_iterations":
                                      RETRY_FACTOR * params.solver.max_iterations})
        return solve_equilibrium(network, s, more, x0=x0, workspace=ws)


@dataclass(frozen=True)
class ConsensusRun:
    """One run. strain (K+1, M); levels (K+1, M); disagreement, bend_angle_deg,
    mean_curvature, row_chord_angle_deg, mean_strain: (K+1,); x_initial, x_final (N, 2) [mm];
    output_initial, output_final (M, 6)."""
    law: str
    alpha: float
    eps_star: float | None
    noise: float
    stuck: tuple
    seed: int
    iterations: int
    stop_reason: str
    seconds: float
    strain: np.ndarray
    levels: np.ndarray
    disagreement: np.ndarray
    bend_angle_deg: np.ndarray
    mean_curvature: np.ndarray
    row_chord_angle_deg: np.ndarray
    mean_strain: np.ndarray
    x_initial: np.ndarray
    x_final: np.ndarray
    output_initial: np.ndarray
    output_final: np.ndarray
    steps_out_of_regime: int
    solver_retries: int = 0


def run_consensus(network, params, levels0, law: str, *, alpha: float | None = None,
                  eps_star: float | None = None, max_iterations: int = MAX_ITERATIONS,
                  stop_fraction: float = STOP_FRACTION, noise: float = 0.0, stuck=(),
                  seed: int = SEED, workspace: FastSolver | None = None, x0=None,
                  diverge_factor: float | None = None, catch_failures: bool = False,
                  retry: bool = True, progress=None, label: str = "consensus") -> ConsensusRun:
    """Iterate a feedback law from ``levels0`` until the stopping rule.

    noise : sd of white Gaussian noise added to every sensor output each iteration before
        the module means are taken (the true strains are logged); seeded by ``seed``.
    stuck : module ids that never change their level.
    diverge_factor : stop (reason ``diverged``) once disagreement > factor x initial.
    catch_failures : a ConvergenceError ends the run (reason ``solver failed``) instead of
        propagating.
    retry : retry a failed warm solve once with RETRY_FACTOR x the Newton step cap.
    progress : optional callback ``progress(label, done, total, note)``, every 25 iterations.
    The workspace's kept factor and margins carry over between iterations (see
    ``FastSolver``): they change how fast each warm solve is, not which minimum it certifies.
    """
    if law not in LAWS:
        raise InputError(f"law {law!r}: expected one of {', '.join(LAWS)}")
    alpha = params.consensus.alpha if alpha is None else float(alpha)
    if not (math.isfinite(alpha) and alpha >= 0):
        raise InputError(f"alpha = {alpha!r}: expected a number >= 0")
    if not (math.isfinite(noise) and noise >= 0):
        raise InputError(f"noise = {noise!r}: expected a standard deviation >= 0")
    m = network.n_modules
    s = check_levels(levels0, m).copy()
    stuck = tuple(int(i) for i in stuck)
    if any(not 0 <= i < m for i in stuck):
        raise InputError(f"stuck modules {stuck}: expected ids in 0..{m - 1}")
    stuck_mask = np.zeros(m, dtype=bool)
    stuck_mask[list(stuck)] = True
    rng = np.random.default_rng(seed)
    retries = [0]

    def count_retry():
        retries[0] += 1
    nb = np.asarray(network.neighbour)
    ws = workspace if workspace is not None else FastSolver(network)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)     # counted from in_regime
        res = solve_equilibrium(network, s, params, x0=x0, workspace=ws)
        n_out = int(not res.in_regime)
        out = sensor_output(res.x, network, s, params)
        x_init, out_init = res.x, out
        eps = out.mean(axis=1)
        S, Lv = [eps], [s.copy()]
        b = bend_metrics(res.x, network)
        B, K, R = [b["bend_angle_deg"]], [b["mean_curvature"]], [b["row_chord_angle_deg"]]
        d0 = float(eps.std())
        D = [d0]
        reason = "max_iterations"
        k = 0
        for k in range(1, max_iterations + 1):
            meas = eps if noise == 0 else (
                out + noise * rng.standard_normal(out.shape)).mean(axis=1)
            s = consensus_step(s, feedback(law, meas, nb, eps_star), alpha, stuck=stuck_mask)
            try:
                if retry:
                    res = _solve_with_retry(network, s, params, res.x, ws, count_retry)
                else:
                    res = solve_equilibrium(network, s, params, x0=res.x, workspace=ws)
            except ConvergenceError:
                if not catch_failures:
                    raise
                reason = "solver failed"
                k -= 1
                break
            n_out += not res.in_regime
            out = sensor_output(res.x, network, s, params)
            eps = out.mean(axis=1)
            d = float(eps.std())
            b = bend_metrics(res.x, network)
            S.append(eps)
            Lv.append(s.copy())
            D.append(d)
            B.append(b["bend_angle_deg"])
            K.append(b["mean_curvature"])
            R.append(b["row_chord_angle_deg"])
            if progress is not None and k % 25 == 0:
                progress(label, k, max_iterations, f"disagreement {d:.3g}")
            if d < stop_fraction * d0:
                reason = "disagreement below stop fraction"
                break
            if diverge_factor is not None and d > diverge_factor * d0:
                reason = "diverged"
                break
    if progress is not None:
        progress(label, None, None, f"{k} iterations, disagreement {D[-1]:.3g} ({reason})")
    S = np.array(S)
    return ConsensusRun(
        law=law, alpha=alpha, eps_star=eps_star, noise=float(noise), stuck=stuck, seed=seed,
        iterations=len(D) - 1, stop_reason=reason, seconds=time.perf_counter() - t0,
        strain=S, levels=np.array(Lv), disagreement=np.array(D),
        bend_angle_deg=np.array(B), mean_curvature=np.array(K),
        row_chord_angle_deg=np.array(R), mean_strain=S.mean(axis=1), x_initial=x_init,
        x_final=res.x, output_initial=out_init, output_final=out,
        steps_out_of_regime=int(n_out), solver_retries=retries[0])


def block_changes(run: ConsensusRun, block: int = BLOCK) -> tuple[np.ndarray, np.ndarray,
                                                                   np.ndarray]:
    """Fig. 5c: iteration index k, mean over modules of eps(k + block) - eps(k), and of its
    absolute value, for k = 0, block, 2 block, ..."""
    idx = np.arange(0, len(run.strain) - block, block)
    dlt = run.strain[idx + block] - run.strain[idx]
    return idx, dlt.mean(axis=1), np.abs(dlt).mean(axis=1)


def non_monotonic(series, noise: float = 0.0) -> dict:
    """Whether a series is non-monotonic beyond its numerical ``noise`` (>= 0): it changes
    sign (entries > noise and < -noise both occur, in either order), or it has a peak (a
    rise followed by a fall, each > noise) or a trough (a fall followed by a rise)."""
    y = np.asarray(series, dtype=float)
    tol = max(float(noise), 0.0)
    out = {"non_monotonic": False, "sign_change": False, "largest_peak": 0.0,
           "largest_trough": 0.0, "noise": tol}
    if len(y) < 2:
        return out
    sgn = np.sign(y[np.abs(y) > tol])
    sign_change = bool((np.diff(sgn) != 0).any()) if len(sgn) > 1 else False
    peak = trough = 0.0
    if len(y) >= 3:
        pre_min, pre_max = np.minimum.accumulate(y)[:-2], np.maximum.accumulate(y)[:-2]
        post_min = np.minimum.accumulate(y[::-1])[::-1][2:]
        post_max = np.maximum.accumulate(y[::-1])[::-1][2:]
        mid = y[1:-1]
        peak = float(np.minimum(mid - pre_min, mid - post_min).max())
        trough = float(np.minimum(pre_max - mid, post_max - mid).max())
    out.update(non_monotonic=bool(sign_change or peak > tol or trough > tol),
               sign_change=sign_change, largest_peak=peak, largest_trough=trough)
    return out


def series_noise(a, b) -> float:
    """Numerical noise of a series: max |a - b| over their common length (two runs of the
    same law at gtol and gtol x NOISE_GTOL_FACTOR)."""
    n = min(len(a), len(b))
    return float(np.abs(np.asarray(a[:n]) - np.asarray(b[:n])).max()) if n else 0.0


def iterations_to_fraction(disagreement, fraction: float) -> int | None:
    hit = np.flatnonzero(np.asarray(disagreement) <= fraction * disagreement[0])
    return int(hit[0]) if len(hit) else None


def run_summary(run: ConsensusRun) -> dict:
    """The per-law record of consensus.json (claims added by ``claims_for``)."""
    idx, dmean, dabs = block_changes(run)
    return {
        "alpha": run.alpha, "eps_star": run.eps_star, "iterations": run.iterations,
        "stop_reason": run.stop_reason, "seconds": run.seconds,
        "seconds_per_iteration": run.seconds / max(run.iterations, 1),
        "initial_disagreement": float(run.disagreement[0]),
        "final_disagreement": float(run.disagreement[-1]),
        "initial_bend": float(run.bend_angle_deg[0]), "final_bend": float(run.bend_angle_deg[-1]),
        "bend_unit": "deg (mean total turning of the row centre lines)",
        "initial_mean_curvature": float(run.mean_curvature[0]),
        "final_mean_curvature": float(run.mean_curvature[-1]),
        "initial_row_chord_angle_deg": float(run.row_chord_angle_deg[0]),
        "final_row_chord_angle_deg": float(run.row_chord_angle_deg[-1]),
        "iterations_to_half_disagreement": iterations_to_fraction(run.disagreement, 0.5),
        "initial_mean_strain": float(run.mean_strain[0]),
        "final_mean_strain": float(run.mean_strain[-1]),
        "initial_mean_level": float(run.levels[0].mean()),
        "final_mean_level": float(run.levels[-1].mean()),
        "final_level_range": [float(run.levels[-1].min()), float(run.levels[-1].max())],
        "modules_at_clip_bounds": int(((run.levels[-1] <= 0) | (run.levels[-1] >= 1)).sum()),
        "steps_out_of_regime": run.steps_out_of_regime,
        "solver_retries": run.solver_retries,
        "block_change": {"block": BLOCK, "iteration": idx.tolist(),
                         "mean_change": dmean.tolist(), "mean_abs_change": dabs.tolist()},
        "history": {"disagreement": run.disagreement.tolist(),
                    "bend_angle_deg": run.bend_angle_deg.tolist(),
                    "mean_curvature": run.mean_curvature.tolist(),
                    "mean_strain": run.mean_strain.tolist()},
    }


def claims_for(summary: dict, other: dict | None = None, *, noise: float = 0.0) -> dict:
    """The paper's claims, each a boolean with its numbers and fixed threshold (``noise``:
    the block-change series' numerical noise, see ``series_noise``)."""
    ib, fb = abs(summary["initial_bend"]), abs(summary["final_bend"])
    idg, fdg = summary["initial_disagreement"], summary["final_disagreement"]
    nm = non_monotonic(summary["block_change"]["mean_change"], noise)
    c = {
        "straightens_bend": {"value": fb <= BEND_CLAIM_FRACTION * ib,
                             "final_over_initial": fb / ib if ib else None,
                             "threshold": BEND_CLAIM_FRACTION},
        "reaches_consensus": {"value": fdg <= DISAGREEMENT_CLAIM_FRACTION * idg,
                              "final_over_initial": fdg / idg if idg else None,
                              "threshold": DISAGREEMENT_CLAIM_FRACTION,
                              "iterations_to_threshold": iterations_to_fraction(
                                  summary["history"]["disagreement"],
                                  DISAGREEMENT_CLAIM_FRACTION),
                              "stop_reason": summary["stop_reason"]},
        "change_in_average_strain_non_monotonic": {"value": nm["non_monotonic"], **nm},
    }
    c["straightens"] = {"value": c["straightens_bend"]["value"] and
                        c["reaches_consensus"]["value"],
                        "meaning": "straightens_bend and reaches_consensus"}
    if other is not None:
        a, b = summary["iterations_to_half_disagreement"], other["iterations_to_half_disagreement"]
        c["acts_faster_than_communication"] = {
            "value": a is not None and (b is None or a < b),
            "iterations_to_half": a, "communication_iterations_to_half": b}
    return c


# --------------------------------------------------------------------------- linear analysis
def strain_jacobian(network, params, levels, x0, workspace, h: float = 1e-5,
                    gtol: float = 1e-9) -> np.ndarray:
    """J[i, k] = d eps_i / d s_k (M, M) by central differences of warm solves (one-sided at
    the clip bounds), at a tight gradient tolerance. Eq. (1) in vector compression mode takes
    |f_int + f_beta|, which has a kink where a contact's squeezes balance; J is the local
    derivative at the given state (h = 1e-4 and 1e-5 agree to ~1e-3 in alpha_crit)."""
    pt = params.replace(solver={"gtol": gtol})
    s = np.asarray(levels, dtype=float)
    m = len(s)
    J = np.empty((m, m))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        base = solve_equilibrium(network, s, pt, x0=x0, workspace=workspace)
        for k in range(m):
            hp, hm = min(h, 1 - s[k]), min(h, s[k])
            e = []
            for dv in (hp, -hm):
                sk = s.copy()
                sk[k] += dv
                r = solve_equilibrium(network, sk, pt, x0=base.x, workspace=workspace)
                e.append(sensor_output(r.x, network, sk, pt).mean(axis=1))
            J[:, k] = (e[0] - e[1]) / (hp + hm)
    return J


def iteration_spectrum(J, layout, law: str) -> dict:
    """Eigenvalues nu of K J (K = L or diag(deg)) under ``nu`` (an array, not in the JSON
    record) and the critical alpha with summary numbers."""
    nb, mask, deg = contact_graph(layout)
    Kmat = laplacian(layout) if law == "communication" else np.diag(deg.astype(float))
    nu = np.linalg.eigvals(Kmat @ J)
    trivial = None
    if law == "communication":        # 1^T L = 0: the level sum is invariant (eigenvalue 0)
        kk = int(np.argmin(np.abs(nu)))
        trivial = complex(nu[kk])
        nu = np.delete(nu, kk)
    if (nu.real <= 0).any():
        a_crit = 0.0
    else:
        a_crit = float((2 * nu.real / np.abs(nu) ** 2).min())
    return {"law": law, "alpha_crit": a_crit, "nu_min_real": float(nu.real.min()),
            "nu_max_abs": float(np.abs(nu).max()), "nu_max_imag": float(np.abs(nu.imag).max()),
            "trivial_eigenvalue": None if trivial is None else abs(trivial),
            "J_asymmetry": float(np.abs(J - J.T).max() / np.abs(J).max()),
            "J_diag_mean": float(np.diag(J).mean()),
            "nu": nu}


def spectral_radius(spec: dict, alpha: float) -> float:
    return float(np.abs(1 - alpha * spec["nu"]).max())


# --------------------------------------------------------------------------- the experiment
@dataclass(frozen=True)
class ConsensusExperiment:
    """The consensus experiment: ``record`` is the content of consensus.json; beside it the
    runs and arrays behind the figures. runs: {law: ConsensusRun}; network: the sheet;
    spectra: {law: (M-1 or M,) complex eigenvalues nu of K J} (alpha sweep only);
    robustness_disagreement: {law: [(K+1,) disagreement per robustness case]}."""
    record: dict
    runs: dict
    network: Network
    spectra: dict
    robustness_disagreement: dict

    def to_json(self) -> str:
        return to_json(self.record)


def run_experiment(params, *, cols=19, rows=11, max_iterations=MAX_ITERATIONS,
                   alphas=ALPHA_SWEEP, noise_levels=NOISE_LEVELS, stuck_counts=STUCK_COUNTS,
                   seed=SEED, sweep=True, robustness=True, progress=None,
                   mapper=None, sweep_max_iterations=SWEEP_MAX_ITERATIONS
                   ) -> ConsensusExperiment:
    """Both laws on the bent sheet, the alpha sweep and the robustness runs.

    sweep_max_iterations : cap of the alpha sweep's runs from the bent start.

    progress : optional callback ``progress(stage, done, total, note)``.
    mapper : runs the sweeps' independent tasks (None: ``serial_map``; the application layer
        may pass a parallel one, e.g. on Dask: the record is the same)."""
    mapper = serial_map if mapper is None else mapper
    from .layout import sheet
    from .network import network_for
    lay = sheet(cols, rows)
    s0 = bent_levels(lay)
    net = network_for(lay, params, s0)
    ws = FastSolver(net)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        x_bent = solve_equilibrium(net, s0, params, workspace=ws).x
    alpha = params.consensus.alpha

    def both_laws(p, xb, w, label=""):
        c = run_consensus(net, p, s0, "communication", alpha=alpha, x0=xb, workspace=w,
                          max_iterations=max_iterations, stop_fraction=LAW_STOP_FRACTION,
                          progress=progress, label=f"consensus communication{label}")
        pr = run_consensus(net, p, s0, "proprioceptive", alpha=alpha,
                           eps_star=float(c.mean_strain[-1]), x0=xb, workspace=w,
                           max_iterations=max_iterations, stop_fraction=LAW_STOP_FRACTION,
                           progress=progress, label=f"consensus proprioceptive{label}")
        return c, pr
    comm, prop = both_laws(params, x_bent, ws)
    eps_star = float(comm.mean_strain[-1])
    # the numerical noise of Fig. 5c's series: both laws again at gtol / 100
    p_fine = params.replace(solver={"gtol": params.solver.gtol * NOISE_GTOL_FACTOR})
    ws_fine = FastSolver(net)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        x_fine = solve_equilibrium(net, s0, p_fine, workspace=ws_fine).x
    fine = both_laws(p_fine, x_fine, ws_fine, f" (gtol x {NOISE_GTOL_FACTOR:g})")
    laws = {"communication": run_summary(comm), "proprioceptive": run_summary(prop)}
    noise = {law: series_noise(block_changes(r)[1], block_changes(f)[1])
             for law, r, f in zip(LAWS, (comm, prop), fine)}
    laws["communication"]["claims"] = claims_for(laws["communication"],
                                                 noise=noise["communication"])
    laws["proprioceptive"]["claims"] = claims_for(laws["proprioceptive"], laws["communication"],
                                                  noise=noise["proprioceptive"])
    runs = {"communication": comm, "proprioceptive": prop}
    rec = {"layout": lay.name, "initial": "bent (row i at level (i+1)/R)",
           "alpha": alpha, "eps_star": eps_star,
           "eps_star_note": "final mean strain of the communication run (paper: 7.8 in its units)",
           "stop_rule": {"stop_fraction": LAW_STOP_FRACTION, "max_iterations": max_iterations},
           "thresholds": {"bend_fraction": BEND_CLAIM_FRACTION,
                          "disagreement_fraction": DISAGREEMENT_CLAIM_FRACTION,
                          "nonmonotonic_noise": noise,
                          "nonmonotonic_noise_gtol_factor": NOISE_GTOL_FACTOR, "block": BLOCK},
           "seconds_both_laws": comm.seconds + prop.seconds,
           **laws}
    rec["claims"] = {
        "communication_straightens": laws["communication"]["claims"]["straightens"]["value"],
        "proprioceptive_straightens": laws["proprioceptive"]["claims"]["straightens"]["value"],
        "proprioceptive_acts_faster":
            laws["proprioceptive"]["claims"]["acts_faster_than_communication"]["value"],
        "communication_change_non_monotonic": laws["communication"]["claims"][
            "change_in_average_strain_non_monotonic"]["value"],
        "proprioceptive_change_non_monotonic": laws["proprioceptive"]["claims"][
            "change_in_average_strain_non_monotonic"]["value"],
    }
    spectra, rob_d = {}, {}
    if sweep:
        rec["alpha_sweep"], spectra = alpha_sweep(net, params, s0, x_bent, ws, runs, eps_star,
                                                  alphas, seed=seed, progress=progress,
                                                  mapper=mapper,
                                                  max_iterations=sweep_max_iterations)
        if progress is not None:
            progress("alpha bound check", None, None, "magnitude compression mode")
        rec["alpha_sweep"]["magnitude_mode_check"] = bound_check(net, params, s0, x_bent, ws,
                                                                 seed=seed)
    if robustness:
        rec["robustness"], rob_d = robustness_runs(net, params, s0, x_bent, ws, runs, eps_star,
                                                   noise_levels, stuck_counts, seed,
                                                   progress=progress, mapper=mapper)
    return ConsensusExperiment(record=rec, runs=runs, network=net, spectra=spectra,
                               robustness_disagreement=rob_d)


def step_rate(levels, window: int = 10) -> float | None:
    """Observed growth factor per iteration of the level step |s_{k+1} - s_k|: the ratio of
    its mean over the last ``window`` steps to its mean over the first ``window``, to the
    power 1 / (steps between them). > 1: the perturbation grows. (A stable run's steps decay
    to the solver-tolerance floor, ~1e-7 in level, which biases the factor towards 1 but
    keeps it below 1.)"""
    st = np.linalg.norm(np.diff(np.asarray(levels), axis=0), axis=1)
    window = min(window, (len(st) - 1) // 2)
    if window < 1:
        return None
    a, b = st[:window].mean(), st[-window:].mean()
    if a <= 0 or b <= 0:
        return None
    return float((b / a) ** (1.0 / (len(st) - window)))


def serial_map(fn, arglist, on_done=None) -> list:
    """The default ``mapper`` of the sweeps: ``[fn(*args) for args in arglist]`` in order;
    ``on_done(k, result)`` after each. A parallel mapper (e.g. on Dask, from the application
    layer) must return the same list."""
    out = []
    for k, args in enumerate(arglist):
        out.append(fn(*args))
        if on_done is not None:
            on_done(k, out[-1])
    return out


def _run_row(r) -> dict:
    return {"stop_reason": r.stop_reason, "iterations": r.iterations,
            "final_disagreement_over_initial": float(r.disagreement[-1] / r.disagreement[0]),
            "min_disagreement_over_initial": float(r.disagreement.min() / r.disagreement[0]),
            "final_bend": float(r.bend_angle_deg[-1]), "seconds": r.seconds,
            "solver_retries": r.solver_retries, "steps_out_of_regime": r.steps_out_of_regime}


def alpha_task(net, params, s0, x_bent, law, alpha, eps_star, s_local, x_local, from_bent,
               max_iterations, local_iterations) -> tuple:
    """One alpha of the sweep, on a fresh solver workspace (so the answer does not depend on
    which task ran before): the run from the bent start (if ``from_bent``) and the local run
    from ``s_local``. Returns (run row or None, (observed local rate, stop reason, seconds,
    retries))."""
    ws = FastSolver(net)
    r = None
    if from_bent:
        r = _run_row(run_consensus(net, params, s0, law, alpha=alpha, eps_star=eps_star,
                                   x0=x_bent, workspace=ws, max_iterations=max_iterations,
                                   diverge_factor=DIVERGE_FACTOR, catch_failures=True,
                                   retry=False))
    rl = run_consensus(net, params, s_local, law, alpha=alpha, eps_star=eps_star, x0=x_local,
                       workspace=ws, max_iterations=local_iterations, stop_fraction=0.0,
                       diverge_factor=1e3, catch_failures=True, retry=False)
    obs = step_rate(rl.levels) if rl.stop_reason != "solver failed" else None
    return r, (obs, rl.stop_reason, rl.seconds, rl.solver_retries)


def alpha_sweep(net, params, s0, x_bent, ws, runs, eps_star, alphas, *,
                max_iterations=SWEEP_MAX_ITERATIONS,
                local_iterations=100, perturbation=1e-4, seed=SEED,
                progress=None, mapper=serial_map) -> tuple[dict, dict]:
    """For each law and alpha: (a) a run from the bent start to the stopping rule (cap
    ``max_iterations``); (b) a local-stability run: from that law's alpha = 0.001 end state
    with seeded level perturbations of sd ``perturbation``, ``local_iterations`` steps with no
    stopping rule, and the observed growth factor of the level step per iteration (> 1:
    diverging). The prediction: J at the same end state, rho(T) = max |1 - alpha nu|.
    Each alpha is one ``alpha_task`` (a fresh workspace), run through ``mapper`` (default
    ``serial_map``; a parallel one gives the same record). ``ws`` serves the Jacobians.
    Returns (the ``alpha_sweep`` record, {law: eigenvalues nu})."""
    out = {"alphas": list(alphas), "max_iterations": max_iterations,
           "local_iterations": local_iterations, "perturbation": perturbation,
           "diverge_factor": DIVERGE_FACTOR,
           "observed_rate": "growth of |s_{k+1} - s_k| per iteration, mean of the last 10 "
                            "local steps over the first 10 (step_rate)",
           "workspace": "a fresh solver workspace per alpha"}
    rng = np.random.default_rng(seed)
    nus, specs, jac_s, jobs = {}, {}, {}, []
    out["newton_cap"] = params.solver.max_iterations
    for law in LAWS:
        base = runs[law]
        t0 = time.perf_counter()
        J = strain_jacobian(net, params, base.levels[-1], base.x_final, ws)
        specs[law] = iteration_spectrum(J, net.layout, law)
        jac_s[law] = time.perf_counter() - t0
        for a in alphas:       # perturbations drawn in the serial order: law, then alpha
            s_loc = np.clip(base.levels[-1] + perturbation * rng.standard_normal(net.n_modules),
                            0, 1)
            jobs.append((law, a, (net, params, s0, x_bent, law, a, eps_star, s_loc,
                                  base.x_final, a != base.alpha, max_iterations,
                                  local_iterations)))

    n_done = [0]

    def done(k, res):               # k: the task's index; tasks may end in any order
        n_done[0] += 1
        if progress is not None:
            law, a, _ = jobs[k]
            obs = res[1][0]
            progress("alpha sweep", n_done[0], len(jobs),
                     f"{law} alpha {a:g}: local rate {'-' if obs is None else f'{obs:.4f}'}")
    results = mapper(alpha_task, [j[2] for j in jobs], on_done=done)
    for law in LAWS:
        base, spec = runs[law], specs[law]
        rows = []
        for (lw, a, _), (r, (obs, local_reason, local_s, local_retries)) in zip(jobs, results):
            if lw != law:
                continue
            r = r if r is not None else _run_row(base)
            conv = r["stop_reason"] == "disagreement below stop fraction"
            rows.append({"alpha": a, "converged_from_bent": conv,
                         "stop_reason": r["stop_reason"], "iterations": r["iterations"],
                         "final_disagreement_over_initial": r["final_disagreement_over_initial"],
                         "min_disagreement_over_initial": r["min_disagreement_over_initial"],
                         "final_bend": r["final_bend"],
                         "predicted_spectral_radius": spectral_radius(spec, a),
                         "observed_local_rate": obs,
                         "local_stop_reason": local_reason,
                         "locally_stable_observed": obs is not None and obs < 1.0,
                         "locally_stable_predicted": spectral_radius(spec, a) < 1.0,
                         "seconds": r["seconds"] + local_s,
                         "solver_retries": r["solver_retries"] + local_retries,
                         "steps_out_of_regime": r["steps_out_of_regime"]})
        nus[law] = spec["nu"]
        out[law] = {
            "alpha_crit_predicted": spec["alpha_crit"],
            "alpha_crit_observed": _crossing(rows),
            "spectrum": {k: v for k, v in spec.items() if k != "nu"},
            "jacobian_seconds": jac_s[law],
            "linearised_at": "final state of the alpha = 0.001 run",
            "largest_alpha_converging_from_bent": max(
                (r["alpha"] for r in rows if r["converged_from_bent"]), default=None),
            "smallest_alpha_failing_from_bent": min(
                (r["alpha"] for r in rows if not r["converged_from_bent"]), default=None),
            "runs": rows,
        }
    return out, nus


BOUND_CHECK_FACTORS = (0.8, 0.95, 1.05, 1.25)


def bound_check(net, params, s0, x_bent, ws, *, compression="magnitude",
                law="proprioceptive", factors=BOUND_CHECK_FACTORS, local_iterations=100,
                perturbation=1e-4, seed=SEED) -> dict:
    """The same linear-stability test with another compression mode: eps* from that mode's
    communication run, J at the law's end state (stop rule 1e-4), local runs at
    ``factors`` x alpha_crit. In ``magnitude`` mode Eq. (1) has no |vector sum| kink at
    balanced contacts, so the linearisation should be sharp there."""
    p = params.replace(sensor={"compression": compression})
    comm = run_consensus(net, p, s0, "communication", x0=x_bent, workspace=ws,
                         max_iterations=MAX_ITERATIONS)
    es = float(comm.mean_strain[-1])
    base = run_consensus(net, p, s0, law, eps_star=es, x0=x_bent, workspace=ws,
                         stop_fraction=1e-4, max_iterations=MAX_ITERATIONS)
    J = strain_jacobian(net, p, base.levels[-1], base.x_final, ws)
    spec = iteration_spectrum(J, net.layout, law)
    rng = np.random.default_rng(seed)
    rows = []
    for f in factors:
        a = f * spec["alpha_crit"]
        s = np.clip(base.levels[-1] + perturbation * rng.standard_normal(net.n_modules), 0, 1)
        r = run_consensus(net, p, s, law, alpha=a, eps_star=es, x0=base.x_final, workspace=ws,
                          max_iterations=local_iterations, stop_fraction=0.0, diverge_factor=1e3,
                          catch_failures=True, retry=False)
        obs = step_rate(r.levels)
        rows.append({"factor": f, "alpha": a, "predicted_spectral_radius": spectral_radius(spec, a),
                     "observed_local_rate": obs, "stop_reason": r.stop_reason,
                     "agrees": obs is not None and (obs < 1) == (spectral_radius(spec, a) < 1)})
    return {"compression": compression, "law": law, "eps_star": es,
            "communication_iterations": comm.iterations, "law_iterations": base.iterations,
            "alpha_crit_predicted": spec["alpha_crit"],
            "spectrum": {k: v for k, v in spec.items() if k != "nu"},
            "runs": rows, "all_agree": all(r["agrees"] for r in rows)}


def _crossing(rows):
    """alpha where the observed local rate crosses 1 (linear interpolation between the grid
    points around the first crossing; a failed local run counts as diverging)."""
    pts = [(r["alpha"], r["observed_local_rate"]) for r in rows]
    for (a0, r0), (a1, r1) in zip(pts, pts[1:]):
        if r0 is not None and r0 < 1 and (r1 is None or r1 >= 1):
            if r1 is None:
                return {"alpha": a1, "bracket": [a0, a1], "interpolated": False}
            return {"alpha": a0 + (1 - r0) * (a1 - a0) / (r1 - r0), "bracket": [a0, a1],
                    "interpolated": True}
    return None


def robustness_task(net, params, s0, x_bent, law, alpha, eps_star, cap, kind, value,
                    stuck, seed) -> tuple:
    """One robustness case on a fresh workspace: (row, disagreement array)."""
    r = run_consensus(net, params, s0, law, alpha=alpha, eps_star=eps_star, x0=x_bent,
                      workspace=FastSolver(net), max_iterations=cap,
                      noise=value if kind == "noise" else 0.0, stuck=stuck, seed=seed,
                      catch_failures=True)
    tail = r.disagreement[-max(1, len(r.disagreement) // 10):]
    row = {"kind": kind, "value": value, "seed": seed, "iterations": r.iterations,
           "stop_reason": r.stop_reason,
           "final_disagreement_over_initial": float(r.disagreement[-1] / r.disagreement[0]),
           "tail_mean_disagreement_over_initial": float(tail.mean() / r.disagreement[0]),
           "min_disagreement_over_initial": float(r.disagreement.min() / r.disagreement[0]),
           "final_bend": float(r.bend_angle_deg[-1]),
           "final_bend_over_initial": float(abs(r.bend_angle_deg[-1]) /
                                            abs(r.bend_angle_deg[0])),
           "final_mean_strain": float(r.mean_strain[-1]),
           "solver_retries": r.solver_retries,
           "steps_out_of_regime": r.steps_out_of_regime,
           "seconds": r.seconds}
    return row, r.disagreement


def robustness_runs(net, params, s0, x_bent, ws, runs, eps_star, noise_levels, stuck_counts,
                    seed, *, progress=None, mapper=serial_map) -> tuple[dict, dict]:
    """White sensor noise and stuck modules; each capped at 1.5x the clean run's iterations,
    each case a ``robustness_task`` (a fresh workspace) run through ``mapper``.
    Returns (the ``robustness`` record, {law: [disagreement array per case]})."""
    rng = np.random.default_rng(seed)
    m = net.n_modules
    stuck_sets = {n: tuple(sorted(int(i) for i in rng.choice(m, size=n, replace=False)))
                  for n in stuck_counts}
    out = {"seed": seed, "noise_unit": "per-sensor sd [sensor units], white, each iteration",
           "stuck_modules": {str(n): list(v) for n, v in stuck_sets.items()},
           "stuck_note": "stuck modules keep their initial (bent) level",
           "workspace": "a fresh solver workspace per case"}
    cases = [("noise", v) for v in noise_levels] + [("stuck", n) for n in stuck_counts]
    caps = {law: max(200, int(1.5 * runs[law].iterations)) for law in LAWS}
    jobs = [(law, (net, params, s0, x_bent, law, runs[law].alpha, eps_star, caps[law], kind,
                   v, stuck_sets[v] if kind == "stuck" else (), seed + k))
            for law in LAWS for k, (kind, v) in enumerate(cases)]

    n_done = [0]

    def done(k, res):
        n_done[0] += 1
        if progress is not None:
            progress("robustness", n_done[0], len(jobs),
                     f"{jobs[k][0]} {res[0]['kind']} {res[0]['value']}")
    results = mapper(robustness_task, [j[1] for j in jobs], on_done=done)
    curves = {}
    for law in LAWS:
        base = runs[law]
        rows = {"max_iterations": caps[law], "clean": {
            "final_disagreement_over_initial": float(base.disagreement[-1] / base.disagreement[0]),
            "final_bend": float(base.bend_angle_deg[-1]), "iterations": base.iterations}}
        res = [row for (lw, _), (row, _) in zip(jobs, results) if lw == law]
        curves[law] = [d for (lw, _), (_, d) in zip(jobs, results) if lw == law]
        rows["runs"] = res
        out[law] = rows
    return out, curves
