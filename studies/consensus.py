"""The consensus experiment (paper Sec. V, Fig. 5, and past it): both feedback laws on the
bent sheet, the alpha sweep against the linear stability bound, and the robustness runs
(sensor noise, stuck modules). The laws, runs and bend measures are ``spring_model.consensus``;
this module drives them and keeps their records. Random numbers come only from seeded
generators."""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, replace

import numpy as np

from comparisons.tasks import serial_map
from spring_model.consensus import (BEND_CLAIM_FRACTION, BLOCK, DISAGREEMENT_CLAIM_FRACTION, LAWS,
                                    LAW_STOP_FRACTION, MAX_ITERATIONS, NOISE_GTOL_FACTOR, SEED,
                                    LawSummary, block_changes, claims_for, iteration_spectrum,
                                    run_consensus, run_summary, series_noise, spectral_radius,
                                    strain_jacobian)
from spring_model.equilibrium import solve_equilibrium
from spring_model.layout import bent_levels
from spring_model.network import Network
from spring_model.records import Record, to_json
from spring_model.solvers import FastSolver

DIVERGE_FACTOR = 1.0          # sweep runs stop as diverged when disagreement > initial
ALPHA_SWEEP = (0.001, 0.002, 0.004, 0.006, 0.008, 0.009, 0.0095, 0.01, 0.0105, 0.011,
               0.0115, 0.012, 0.013, 0.015, 0.02)
NOISE_LEVELS = (0.1, 0.3, 1.0, 3.0)    # per-sensor white noise sd [sensor units]
STUCK_COUNTS = (1, 5, 20)
SWEEP_MAX_ITERATIONS = 600   # the alpha sweep's runs from the bent start


def _drop_none(d: dict, *keys) -> dict:
    """``d`` without those of ``keys`` whose value is None (parts not run: absent keys)."""
    for k in keys:
        if d[k] is None:
            del d[k]
    return d


@dataclass(frozen=True)
class Spectrum(Record):
    """Summary numbers of ``iteration_spectrum`` (its eigenvalues ``nu`` left out)."""
    law: str
    alpha_crit: float
    nu_min_real: float
    nu_max_abs: float
    nu_max_imag: float
    trivial_eigenvalue: float | None
    J_asymmetry: float
    J_diag_mean: float

    @classmethod
    def of(cls, spec: dict) -> "Spectrum":
        return cls(**{k: v for k, v in spec.items() if k != "nu"})


@dataclass(frozen=True)
class RunRow(Record):
    """One consensus run of the alpha sweep (``_run_row``)."""
    stop_reason: str
    iterations: int
    final_disagreement_over_initial: float
    min_disagreement_over_initial: float
    final_bend: float
    seconds: float
    solver_retries: int
    steps_out_of_regime: int


@dataclass(frozen=True)
class SweepRun(Record):
    """One alpha of one law's sweep: the run from bent and the local-stability run."""
    alpha: float
    converged_from_bent: bool
    stop_reason: str
    iterations: int
    final_disagreement_over_initial: float
    min_disagreement_over_initial: float
    final_bend: float
    predicted_spectral_radius: float
    observed_local_rate: float | None
    local_stop_reason: str
    locally_stable_observed: bool
    locally_stable_predicted: bool
    seconds: float
    solver_retries: int
    steps_out_of_regime: int


@dataclass(frozen=True)
class Crossing(Record):
    """Where the observed local rate crosses 1 (``_crossing``)."""
    alpha: float
    bracket: list
    interpolated: bool


@dataclass(frozen=True)
class LawSweep(Record):
    alpha_crit_predicted: float
    alpha_crit_observed: Crossing | None
    spectrum: Spectrum
    jacobian_seconds: float
    linearised_at: str
    largest_alpha_converging_from_bent: float | None
    smallest_alpha_failing_from_bent: float | None
    runs: list                                   # [SweepRun]


@dataclass(frozen=True)
class BoundRun(Record):
    factor: float
    alpha: float
    predicted_spectral_radius: float
    observed_local_rate: float | None
    stop_reason: str
    agrees: bool


@dataclass(frozen=True)
class BoundCheck(Record):
    """``bound_check``: the linear-stability test in another compression mode."""
    compression: str
    law: str
    eps_star: float
    communication_iterations: int
    law_iterations: int
    alpha_crit_predicted: float
    spectrum: Spectrum
    runs: list                                   # [BoundRun]
    all_agree: bool


@dataclass(frozen=True)
class AlphaSweep(Record):
    """The ``alpha_sweep`` record; ``magnitude_mode_check`` None (absent from the JSON) until
    ``run_experiment`` adds it."""
    alphas: list
    max_iterations: int
    local_iterations: int
    perturbation: float
    diverge_factor: float
    observed_rate: str
    workspace: str
    newton_cap: int
    communication: LawSweep
    proprioceptive: LawSweep
    magnitude_mode_check: BoundCheck | None = None

    @property
    def laws(self) -> dict:
        return {law: getattr(self, law) for law in LAWS}

    def to_dict(self) -> dict:
        return _drop_none(super().to_dict(), "magnitude_mode_check")


@dataclass(frozen=True)
class RobustnessRun(Record):
    kind: str
    value: float
    seed: int
    iterations: int
    stop_reason: str
    final_disagreement_over_initial: float
    tail_mean_disagreement_over_initial: float
    min_disagreement_over_initial: float
    final_bend: float
    final_bend_over_initial: float
    final_mean_strain: float
    solver_retries: int
    steps_out_of_regime: int
    seconds: float


@dataclass(frozen=True)
class CleanRun(Record):
    final_disagreement_over_initial: float
    final_bend: float
    iterations: int


@dataclass(frozen=True)
class LawRobustness(Record):
    max_iterations: int
    clean: CleanRun
    runs: list                                   # [RobustnessRun]


@dataclass(frozen=True)
class Robustness(Record):
    """The ``robustness`` record. stuck_modules: {str(count): [module ids]}."""
    seed: int
    noise_unit: str
    stuck_modules: dict
    stuck_note: str
    workspace: str
    communication: LawRobustness
    proprioceptive: LawRobustness

    @property
    def laws(self) -> dict:
        return {law: getattr(self, law) for law in LAWS}


@dataclass(frozen=True)
class StopRule(Record):
    stop_fraction: float
    max_iterations: int


@dataclass(frozen=True)
class Thresholds(Record):
    """Claim thresholds. nonmonotonic_noise: {law: noise of its block-change series}."""
    bend_fraction: float
    disagreement_fraction: float
    nonmonotonic_noise: dict
    nonmonotonic_noise_gtol_factor: float
    block: int


@dataclass(frozen=True)
class HeadlineClaims(Record):
    communication_straightens: bool
    proprioceptive_straightens: bool
    proprioceptive_acts_faster: bool
    communication_change_non_monotonic: bool
    proprioceptive_change_non_monotonic: bool


@dataclass(frozen=True)
class ConsensusRecord(Record):
    """The content of consensus.json; ``alpha_sweep`` / ``robustness`` None (absent from the
    JSON) when not run."""
    layout: str
    initial: str
    alpha: float
    eps_star: float
    eps_star_note: str
    stop_rule: StopRule
    thresholds: Thresholds
    seconds_both_laws: float
    communication: LawSummary
    proprioceptive: LawSummary
    claims: HeadlineClaims
    alpha_sweep: AlphaSweep | None = None
    robustness: Robustness | None = None

    @property
    def laws(self) -> dict:
        """{law: LawSummary}."""
        return {law: getattr(self, law) for law in LAWS}

    def to_dict(self) -> dict:
        return _drop_none(super().to_dict(), "alpha_sweep", "robustness")


@dataclass(frozen=True)
class ConsensusExperiment:
    """The consensus experiment: ``record`` (a ``ConsensusRecord``) is the content of
    consensus.json; beside it the
    runs and arrays behind the figures. runs: {law: ConsensusRun}; network: the sheet;
    spectra: {law: (M-1 or M,) complex eigenvalues nu of K J} (alpha sweep only);
    robustness_disagreement: {law: [(K+1,) disagreement per robustness case]}."""
    record: ConsensusRecord
    runs: dict
    network: Network
    spectra: dict
    robustness_disagreement: dict

    def to_json(self) -> str:
        return to_json(self.record.to_dict())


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
    from spring_model.layout import sheet
    from spring_model.network import network_for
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
    noise = {law: series_noise(block_changes(r)[1], block_changes(f)[1])
             for law, r, f in zip(LAWS, (comm, prop), fine)}
    sc, sp = run_summary(comm), run_summary(prop)
    cc = claims_for(sc, noise=noise["communication"])
    pc = claims_for(sp, sc, noise=noise["proprioceptive"])
    sc, sp = replace(sc, claims=cc), replace(sp, claims=pc)
    runs = {"communication": comm, "proprioceptive": prop}
    spectra, rob_d = {}, {}
    sweep_rec = rob_rec = None
    if sweep:
        sweep_rec, spectra = alpha_sweep(net, params, s0, x_bent, ws, runs, eps_star,
                                         alphas, seed=seed, progress=progress,
                                         mapper=mapper, max_iterations=sweep_max_iterations)
        if progress is not None:
            progress("alpha bound check", None, None, "magnitude compression mode")
        sweep_rec = replace(sweep_rec, magnitude_mode_check=bound_check(net, params, s0, x_bent,
                                                                        ws, seed=seed))
    if robustness:
        rob_rec, rob_d = robustness_runs(net, params, s0, x_bent, ws, runs, eps_star,
                                         noise_levels, stuck_counts, seed,
                                         progress=progress, mapper=mapper)
    rec = ConsensusRecord(
        layout=lay.name, initial="bent (row i at level (i+1)/R)",
        alpha=alpha, eps_star=eps_star,
        eps_star_note="final mean strain of the communication run (paper: 7.8 in its units)",
        stop_rule=StopRule(stop_fraction=LAW_STOP_FRACTION, max_iterations=max_iterations),
        thresholds=Thresholds(bend_fraction=BEND_CLAIM_FRACTION,
                              disagreement_fraction=DISAGREEMENT_CLAIM_FRACTION,
                              nonmonotonic_noise=noise,
                              nonmonotonic_noise_gtol_factor=NOISE_GTOL_FACTOR, block=BLOCK),
        seconds_both_laws=comm.seconds + prop.seconds,
        communication=sc, proprioceptive=sp,
        claims=HeadlineClaims(
            communication_straightens=cc.straightens.value,
            proprioceptive_straightens=pc.straightens.value,
            proprioceptive_acts_faster=pc.acts_faster_than_communication.value,
            communication_change_non_monotonic=cc.change_in_average_strain_non_monotonic.value,
            proprioceptive_change_non_monotonic=pc.change_in_average_strain_non_monotonic.value),
        alpha_sweep=sweep_rec, robustness=rob_rec)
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


def _run_row(r) -> RunRow:
    return RunRow(stop_reason=r.stop_reason, iterations=r.iterations,
                  final_disagreement_over_initial=float(r.disagreement[-1] / r.disagreement[0]),
                  min_disagreement_over_initial=float(r.disagreement.min() / r.disagreement[0]),
                  final_bend=float(r.bend_angle_deg[-1]), seconds=r.seconds,
                  solver_retries=r.solver_retries, steps_out_of_regime=r.steps_out_of_regime)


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
                progress=None, mapper=serial_map) -> tuple[AlphaSweep, dict]:
    """For each law and alpha: (a) a run from the bent start to the stopping rule (cap
    ``max_iterations``); (b) a local-stability run: from that law's alpha = 0.001 end state
    with seeded level perturbations of sd ``perturbation``, ``local_iterations`` steps with no
    stopping rule, and the observed growth factor of the level step per iteration (> 1:
    diverging). The prediction: J at the same end state, rho(T) = max |1 - alpha nu|.
    Each alpha is one ``alpha_task`` (a fresh workspace), run through ``mapper`` (default
    ``serial_map``; a parallel one gives the same record). ``ws`` serves the Jacobians.
    Returns (the ``alpha_sweep`` record, {law: eigenvalues nu})."""
    rng = np.random.default_rng(seed)
    nus, specs, jac_s, jobs = {}, {}, {}, []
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
    per_law = {}
    for law in LAWS:
        base, spec = runs[law], specs[law]
        rows = []
        for (lw, a, _), (r, (obs, local_reason, local_s, local_retries)) in zip(jobs, results):
            if lw != law:
                continue
            r = r if r is not None else _run_row(base)
            conv = r.stop_reason == "disagreement below stop fraction"
            rows.append(SweepRun(
                alpha=a, converged_from_bent=conv,
                stop_reason=r.stop_reason, iterations=r.iterations,
                final_disagreement_over_initial=r.final_disagreement_over_initial,
                min_disagreement_over_initial=r.min_disagreement_over_initial,
                final_bend=r.final_bend,
                predicted_spectral_radius=spectral_radius(spec, a),
                observed_local_rate=obs,
                local_stop_reason=local_reason,
                locally_stable_observed=obs is not None and obs < 1.0,
                locally_stable_predicted=spectral_radius(spec, a) < 1.0,
                seconds=r.seconds + local_s,
                solver_retries=r.solver_retries + local_retries,
                steps_out_of_regime=r.steps_out_of_regime))
        nus[law] = spec["nu"]
        per_law[law] = LawSweep(
            alpha_crit_predicted=spec["alpha_crit"],
            alpha_crit_observed=_crossing(rows),
            spectrum=Spectrum.of(spec),
            jacobian_seconds=jac_s[law],
            linearised_at="final state of the alpha = 0.001 run",
            largest_alpha_converging_from_bent=max(
                (r.alpha for r in rows if r.converged_from_bent), default=None),
            smallest_alpha_failing_from_bent=min(
                (r.alpha for r in rows if not r.converged_from_bent), default=None),
            runs=rows)
    out = AlphaSweep(
        alphas=list(alphas), max_iterations=max_iterations,
        local_iterations=local_iterations, perturbation=perturbation,
        diverge_factor=DIVERGE_FACTOR,
        observed_rate="growth of |s_{k+1} - s_k| per iteration, mean of the last 10 "
                      "local steps over the first 10 (step_rate)",
        workspace="a fresh solver workspace per alpha",
        newton_cap=params.solver.max_iterations, **per_law)
    return out, nus


BOUND_CHECK_FACTORS = (0.8, 0.95, 1.05, 1.25)


def bound_check(net, params, s0, x_bent, ws, *, compression="magnitude",
                law="proprioceptive", factors=BOUND_CHECK_FACTORS, local_iterations=100,
                perturbation=1e-4, seed=SEED) -> BoundCheck:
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
        rows.append(BoundRun(factor=f, alpha=a,
                             predicted_spectral_radius=spectral_radius(spec, a),
                             observed_local_rate=obs, stop_reason=r.stop_reason,
                             agrees=obs is not None and
                             (obs < 1) == (spectral_radius(spec, a) < 1)))
    return BoundCheck(compression=compression, law=law, eps_star=es,
                      communication_iterations=comm.iterations, law_iterations=base.iterations,
                      alpha_crit_predicted=spec["alpha_crit"], spectrum=Spectrum.of(spec),
                      runs=rows, all_agree=all(r.agrees for r in rows))


def _crossing(rows) -> Crossing | None:
    """alpha where the observed local rate crosses 1 (linear interpolation between the grid
    points around the first crossing; a failed local run counts as diverging)."""
    pts = [(r.alpha, r.observed_local_rate) for r in rows]
    for (a0, r0), (a1, r1) in zip(pts, pts[1:]):
        if r0 is not None and r0 < 1 and (r1 is None or r1 >= 1):
            if r1 is None:
                return Crossing(alpha=a1, bracket=[a0, a1], interpolated=False)
            return Crossing(alpha=a0 + (1 - r0) * (a1 - a0) / (r1 - r0), bracket=[a0, a1],
                            interpolated=True)
    return None


def robustness_task(net, params, s0, x_bent, law, alpha, eps_star, cap, kind, value,
                    stuck, seed) -> tuple:
    """One robustness case on a fresh workspace: (row, disagreement array)."""
    r = run_consensus(net, params, s0, law, alpha=alpha, eps_star=eps_star, x0=x_bent,
                      workspace=FastSolver(net), max_iterations=cap,
                      noise=value if kind == "noise" else 0.0, stuck=stuck, seed=seed,
                      catch_failures=True)
    tail = r.disagreement[-max(1, len(r.disagreement) // 10):]
    row = RobustnessRun(
        kind=kind, value=value, seed=seed, iterations=r.iterations,
        stop_reason=r.stop_reason,
        final_disagreement_over_initial=float(r.disagreement[-1] / r.disagreement[0]),
        tail_mean_disagreement_over_initial=float(tail.mean() / r.disagreement[0]),
        min_disagreement_over_initial=float(r.disagreement.min() / r.disagreement[0]),
        final_bend=float(r.bend_angle_deg[-1]),
        final_bend_over_initial=float(abs(r.bend_angle_deg[-1]) / abs(r.bend_angle_deg[0])),
        final_mean_strain=float(r.mean_strain[-1]),
        solver_retries=r.solver_retries,
        steps_out_of_regime=r.steps_out_of_regime,
        seconds=r.seconds)
    return row, r.disagreement


def robustness_runs(net, params, s0, x_bent, ws, runs, eps_star, noise_levels, stuck_counts,
                    seed, *, progress=None, mapper=serial_map) -> tuple[Robustness, dict]:
    """White sensor noise and stuck modules; each capped at 1.5x the clean run's iterations,
    each case a ``robustness_task`` (a fresh workspace) run through ``mapper``.
    Returns (the ``robustness`` record, {law: [disagreement array per case]})."""
    rng = np.random.default_rng(seed)
    m = net.n_modules
    stuck_sets = {n: tuple(sorted(int(i) for i in rng.choice(m, size=n, replace=False)))
                  for n in stuck_counts}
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
                     f"{jobs[k][0]} {res[0].kind} {res[0].value}")
    results = mapper(robustness_task, [j[1] for j in jobs], on_done=done)
    curves, per_law = {}, {}
    for law in LAWS:
        base = runs[law]
        clean = CleanRun(
            final_disagreement_over_initial=float(base.disagreement[-1] / base.disagreement[0]),
            final_bend=float(base.bend_angle_deg[-1]), iterations=base.iterations)
        res = [row for (lw, _), (row, _) in zip(jobs, results) if lw == law]
        curves[law] = [d for (lw, _), (_, d) in zip(jobs, results) if lw == law]
        per_law[law] = LawRobustness(max_iterations=caps[law], clean=clean, runs=res)
    out = Robustness(seed=seed,
                     noise_unit="per-sensor sd [sensor units], white, each iteration",
                     stuck_modules={str(n): list(v) for n, v in stuck_sets.items()},
                     stuck_note="stuck modules keep their initial (bent) level",
                     workspace="a fresh solver workspace per case", **per_law)
    return out, curves
