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
from .layout import check_levels
from .records import Record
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
SEED = 20240501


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


@dataclass(frozen=True)
class BlockChange(Record):
    """Fig. 5c's series: the change in average strain every ``block`` iterations."""
    block: int
    iteration: list
    mean_change: list
    mean_abs_change: list


@dataclass(frozen=True)
class History(Record):
    """Per-iteration series of one run."""
    disagreement: list
    bend_angle_deg: list
    mean_curvature: list
    mean_strain: list


@dataclass(frozen=True)
class BendClaim(Record):
    value: bool
    final_over_initial: float | None
    threshold: float


@dataclass(frozen=True)
class ConsensusClaim(Record):
    value: bool
    final_over_initial: float | None
    threshold: float
    iterations_to_threshold: int | None
    stop_reason: str


@dataclass(frozen=True)
class NonMonotonicClaim(Record):
    value: bool
    non_monotonic: bool
    sign_change: bool
    largest_peak: float
    largest_trough: float
    noise: float


@dataclass(frozen=True)
class StraightensClaim(Record):
    value: bool
    meaning: str


@dataclass(frozen=True)
class FasterClaim(Record):
    value: bool
    iterations_to_half: int | None
    communication_iterations_to_half: int | None


@dataclass(frozen=True)
class LawClaims(Record):
    """The paper's claims of one law; ``acts_faster_than_communication`` is None (absent from
    the JSON) for the communication law itself."""
    straightens_bend: BendClaim
    reaches_consensus: ConsensusClaim
    change_in_average_strain_non_monotonic: NonMonotonicClaim
    straightens: StraightensClaim
    acts_faster_than_communication: FasterClaim | None = None

    def to_dict(self) -> dict:
        d = super().to_dict()
        if self.acts_faster_than_communication is None:
            del d["acts_faster_than_communication"]
        return d


@dataclass(frozen=True)
class LawSummary(Record):
    """The per-law record of consensus.json (``claims`` set by the caller, see ``claims_for``;
    None: absent from the JSON)."""
    alpha: float
    eps_star: float | None
    iterations: int
    stop_reason: str
    seconds: float
    seconds_per_iteration: float
    initial_disagreement: float
    final_disagreement: float
    initial_bend: float
    final_bend: float
    bend_unit: str
    initial_mean_curvature: float
    final_mean_curvature: float
    initial_row_chord_angle_deg: float
    final_row_chord_angle_deg: float
    iterations_to_half_disagreement: int | None
    initial_mean_strain: float
    final_mean_strain: float
    initial_mean_level: float
    final_mean_level: float
    final_level_range: list
    modules_at_clip_bounds: int
    steps_out_of_regime: int
    solver_retries: int
    block_change: BlockChange
    history: History
    claims: LawClaims | None = None

    def to_dict(self) -> dict:
        d = super().to_dict()
        if self.claims is None:
            del d["claims"]
        return d


def run_summary(run: ConsensusRun) -> LawSummary:
    """The per-law record of consensus.json (claims added with ``claims_for``)."""
    idx, dmean, dabs = block_changes(run)
    return LawSummary(
        alpha=run.alpha, eps_star=run.eps_star, iterations=run.iterations,
        stop_reason=run.stop_reason, seconds=run.seconds,
        seconds_per_iteration=run.seconds / max(run.iterations, 1),
        initial_disagreement=float(run.disagreement[0]),
        final_disagreement=float(run.disagreement[-1]),
        initial_bend=float(run.bend_angle_deg[0]), final_bend=float(run.bend_angle_deg[-1]),
        bend_unit="deg (mean total turning of the row centre lines)",
        initial_mean_curvature=float(run.mean_curvature[0]),
        final_mean_curvature=float(run.mean_curvature[-1]),
        initial_row_chord_angle_deg=float(run.row_chord_angle_deg[0]),
        final_row_chord_angle_deg=float(run.row_chord_angle_deg[-1]),
        iterations_to_half_disagreement=iterations_to_fraction(run.disagreement, 0.5),
        initial_mean_strain=float(run.mean_strain[0]),
        final_mean_strain=float(run.mean_strain[-1]),
        initial_mean_level=float(run.levels[0].mean()),
        final_mean_level=float(run.levels[-1].mean()),
        final_level_range=[float(run.levels[-1].min()), float(run.levels[-1].max())],
        modules_at_clip_bounds=int(((run.levels[-1] <= 0) | (run.levels[-1] >= 1)).sum()),
        steps_out_of_regime=run.steps_out_of_regime,
        solver_retries=run.solver_retries,
        block_change=BlockChange(block=BLOCK, iteration=idx.tolist(),
                                 mean_change=dmean.tolist(), mean_abs_change=dabs.tolist()),
        history=History(disagreement=run.disagreement.tolist(),
                        bend_angle_deg=run.bend_angle_deg.tolist(),
                        mean_curvature=run.mean_curvature.tolist(),
                        mean_strain=run.mean_strain.tolist()),
    )


def claims_for(summary: LawSummary, other: LawSummary | None = None, *,
               noise: float = 0.0) -> LawClaims:
    """The paper's claims, each a boolean with its numbers and fixed threshold (``noise``:
    the block-change series' numerical noise, see ``series_noise``)."""
    ib, fb = abs(summary.initial_bend), abs(summary.final_bend)
    idg, fdg = summary.initial_disagreement, summary.final_disagreement
    nm = non_monotonic(summary.block_change.mean_change, noise)
    bend = BendClaim(value=fb <= BEND_CLAIM_FRACTION * ib,
                     final_over_initial=fb / ib if ib else None,
                     threshold=BEND_CLAIM_FRACTION)
    reach = ConsensusClaim(value=fdg <= DISAGREEMENT_CLAIM_FRACTION * idg,
                           final_over_initial=fdg / idg if idg else None,
                           threshold=DISAGREEMENT_CLAIM_FRACTION,
                           iterations_to_threshold=iterations_to_fraction(
                               summary.history.disagreement, DISAGREEMENT_CLAIM_FRACTION),
                           stop_reason=summary.stop_reason)
    faster = None
    if other is not None:
        a, b = summary.iterations_to_half_disagreement, other.iterations_to_half_disagreement
        faster = FasterClaim(value=a is not None and (b is None or a < b),
                             iterations_to_half=a, communication_iterations_to_half=b)
    return LawClaims(
        straightens_bend=bend, reaches_consensus=reach,
        change_in_average_strain_non_monotonic=NonMonotonicClaim(value=nm["non_monotonic"],
                                                                 **nm),
        straightens=StraightensClaim(value=bend.value and reach.value,
                                     meaning="straightens_bend and reaches_consensus"),
        acts_faster_than_communication=faster)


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
