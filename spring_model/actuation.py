"""Actuation over time (paper Sec. IV-B): each module's level moves toward its commanded
target at the inflation / deflation rate; every time step is a warm-started equilibrium,
and the sensors are logged (time x module x sensor)."""
from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError
from .layout import check_levels
from .network import Network
from .params import Params
from .sensors import sensor_readings
from .solvers import FastSolver
from .equilibrium import solve_equilibrium
from .textfile import read_text

MAX_STEPS = 1_000_000          # time steps of one simulation
MAX_STEP_VALUES = 20_000_000   # time steps x modules kept in the log (12 floats each)


@dataclass(frozen=True)
class Schedule:
    """Timed commands. time : (K,) [s], ascending; module : (K,) id, -1 = every module;
    target : (K,) level in [0, 1]."""
    time: np.ndarray
    module: np.ndarray
    target: np.ndarray


def make_schedule(commands, n_modules: int) -> Schedule:
    """From (time_s, module, target_level) triples; module may be -1 for all."""
    rows = sorted(((float(t), int(m), float(s)) for t, m, s in commands), key=lambda r: r[0])
    seen = {}
    for t, m, s in rows:
        if not math.isfinite(t) or t < 0:
            raise InputError(f"schedule time {t!r}: expected a finite time >= 0 s")
        if not -1 <= m < n_modules:
            raise InputError(f"schedule module {m}: expected -1 (all) or 0..{n_modules - 1}")
        if not (math.isfinite(s) and 0 <= s <= 1):
            raise InputError(f"schedule target level {s!r}: expected a level in [0, 1]")
        for mm in (range(n_modules) if m < 0 else (m,)):
            if (t, mm) in seen:
                raise InputError(f"schedule: two commands for module {mm} at time {t:g} s "
                                 f"(targets {seen[(t, mm)]:g} and {s:g}); expected at most one "
                                 "per module and time")
            seen[(t, mm)] = s
    arr = np.array(rows, dtype=float).reshape(-1, 3)
    return Schedule(time=arr[:, 0], module=arr[:, 1].astype(int), target=arr[:, 2])


def read_schedule(path: str | Path, n_modules: int) -> Schedule:
    """CSV with header ``time_s,module,target_level``; module ``*`` or -1 means all."""
    p = Path(path)
    rd = csv.reader(io.StringIO(read_text(p, "schedule file"), newline=""))
    header = [h.strip() for h in next(rd, [])]
    if header != ["time_s", "module", "target_level"]:
        raise InputError(f"schedule file {p}: header {','.join(header)!r}; expected "
                         "'time_s,module,target_level'")
    cmds = []
    for n, line in enumerate(rd, start=2):
        if not line or all(not c.strip() for c in line):
            continue
        if len(line) != 3:
            raise InputError(f"schedule file {p} line {n}: {len(line)} fields; expected 3")
        try:
            m = -1 if line[1].strip() == "*" else int(line[1])
            cmds.append((float(line[0]), m, float(line[2])))
        except ValueError:
            raise InputError(f"schedule file {p} line {n}: {','.join(line)!r}; expected "
                             "numbers (module an integer or *)") from None
    return make_schedule(cmds, n_modules)


def targets_at(schedule: Schedule, t: float, initial_targets: np.ndarray) -> np.ndarray:
    """Targets in force at time t (commands with time <= t, later ones win)."""
    tg = initial_targets.copy()
    for tc, m, s in zip(schedule.time, schedule.module, schedule.target):
        if tc > t + 1e-9:
            break
        if m < 0:
            tg[:] = s
        else:
            tg[m] = s
    return tg


def step_levels(levels, targets, dt: float, params: Params):
    """Move levels toward targets at the rates (radius rate / (r_max - r_min) per s)."""
    span = params.module.r_max - params.module.r_min
    up = params.module.inflation_rate / span * dt
    down = params.module.deflation_rate / span * dt
    return levels + np.clip(targets - levels, -down, up)


def check_steps(duration: float, dt: float, n_modules: int, *, limits: bool = True) -> int:
    """The number of time steps of a ``duration`` [s] at ``dt`` [s], refused (InputError)
    above MAX_STEPS steps or MAX_STEP_VALUES steps x modules unless ``limits`` is False."""
    if not (math.isfinite(duration) and duration >= 0):
        raise InputError(f"duration = {duration!r}: expected a finite time >= 0 s")
    n = duration / dt
    if limits and (n > MAX_STEPS or n * n_modules > MAX_STEP_VALUES):
        raise InputError(f"duration = {duration:g} s at dt = {dt:g} s: {n:.3g} time steps "
                         f"x {n_modules} modules; expected at most {MAX_STEPS} steps and "
                         f"{MAX_STEP_VALUES} steps x modules")
    return int(round(n))


def level_steps(levels0, schedule: Schedule, n_steps: int, params: Params, level_hook=None):
    """The time loop's levels: yields (k, t, levels) for k = 0 .. n_steps, t = k dt, starting
    at ``levels0`` (M,); each step moves every level toward its commanded target at the
    module's rates (``step_levels``), then applies ``level_hook(t, levels)`` if given. The one
    definition of a rate step that ``simulate`` and the diagnosis's traces share."""
    lv = np.asarray(levels0, dtype=float).copy()
    n = len(lv)
    dt = params.actuation.dt
    targets = lv.copy()
    for k in range(n_steps + 1):
        t = k * dt
        if k > 0:
            targets = targets_at(schedule, t - dt, targets)
            lv = step_levels(lv, targets, dt, params)
            if level_hook is not None:
                lv = check_levels(level_hook(t, lv), n)
        yield k, t, lv.copy()


def settle_time(schedule: Schedule, initial, params: Params) -> float:
    """Time by which every command has been carried out, plus 1 s."""
    span = params.module.r_max - params.module.r_min
    rate = min(params.module.inflation_rate, params.module.deflation_rate) / span
    end = schedule.time.max() if len(schedule.time) else 0.0
    return float(end + 1.0 / rate + 1.0)


@dataclass(frozen=True)
class SimulationLog:
    """time : (T,) [s]; levels : (T, M); output : (T, M, 6) sensor outputs (simulator
    units) and membrane_strain : (T, M, 6), both None when simulated with sensors=False;
    x : (T, N, 2) positions [mm] or None;
    in_regime : (T,) bool, each step's ``EquilibriumResult.in_regime``;
    pressure : (T, M) gauge pressure [kPa] (``SensorReadings.pressure``: NaN on the spring
    model), None when simulated with sensors=False."""
    time: np.ndarray
    levels: np.ndarray
    output: np.ndarray | None
    membrane_strain: np.ndarray | None
    x: np.ndarray | None
    solve_seconds: float
    in_regime: np.ndarray | None = None
    pressure: np.ndarray | None = None


def simulate(network: Network, params: Params, initial_levels, schedule: Schedule,
             duration: float | None = None, *, solver: str = "fast", keep_positions=False,
             progress=None, level_hook=None, limits: bool = True,
             sensors: bool = True) -> SimulationLog:
    """Run the schedule from the equilibrium at ``initial_levels``.

    level_hook : optional f(t, levels) -> levels applied after each rate step. The next rate
        step drives every level back toward its commanded target, so a hook that models a
        leak (a closed valve losing air) must keep its own state and override the level of
        the sealed module on every call (see comparisons/surrogate.py), not just nudge it.
    progress : optional callback ``progress(stage, done, total, note)``, called every ~5 %
        of the time steps.
    limits : refuse more than MAX_STEPS time steps or MAX_STEP_VALUES steps x modules
        (``check_steps``); False lifts them.
    sensors : evaluate Eq. (1) at every step (False: ``output`` and ``membrane_strain`` are
        None, for callers that evaluate the readings themselves from ``x``).
    """
    lv = check_levels(initial_levels, network.n_modules).copy()
    dt = params.actuation.dt
    if duration is None:
        duration = settle_time(schedule, lv, params)
    n_steps = check_steps(duration, dt, network.n_modules, limits=limits)
    ws = FastSolver(network) if solver == "fast" else None
    res = solve_equilibrium(network, lv, params, solver=solver, workspace=ws)
    ts, L, O, S, X, R, Pr = [], [], [], [], [], [], []
    solve_s = res.seconds
    for k, t, lv in level_steps(lv, schedule, n_steps, params, level_hook):
        if k > 0:
            res = solve_equilibrium(network, lv, params, x0=res.x, solver=solver, workspace=ws,
                                    boundary_active=res.boundary_active)
            solve_s += res.seconds
        if sensors:
            rd = sensor_readings(res.x, network, lv, params)
            O.append(rd.output)
            S.append(rd.membrane_strain)
            Pr.append(rd.pressure)
        ts.append(t)
        L.append(lv)
        R.append(res.in_regime)
        if keep_positions:
            X.append(res.x)
        if progress is not None and (k % max(1, n_steps // 20) == 0 or k == n_steps):
            progress("simulate", k, n_steps, f"t = {t:.2f} / {n_steps * dt:.2f} s")
    return SimulationLog(time=np.array(ts), levels=np.array(L),
                         output=np.array(O) if sensors else None,
                         membrane_strain=np.array(S) if sensors else None,
                         x=np.array(X) if keep_positions else None,
                         solve_seconds=solve_s, in_regime=np.array(R, dtype=bool),
                         pressure=np.array(Pr) if sensors else None)


def log_csv_text(log: SimulationLog, trial: int = 0) -> str:
    """The sensor log as CSV ``trial,time_s,module,sensor,value`` (simulator units)."""
    T, M, _ = log.output.shape
    t = np.repeat(log.time, M * 6)
    m = np.tile(np.repeat(np.arange(M), 6), T)
    s = np.tile(np.arange(6), T * M)
    v = log.output.reshape(-1)
    lines = ["trial,time_s,module,sensor,value"]
    lines += [f"{trial},{a:.4f},{b},{c},{d:.10g}" for a, b, c, d in zip(t, m, s, v)]
    return "\n".join(lines) + "\n"


def pressure_csv_text(log: SimulationLog, trial: int = 0) -> str:
    """Each module's pressure sensor as CSV ``trial,time_s,module,pressure_kpa`` (gauge)."""
    T, M = log.pressure.shape
    t = np.repeat(log.time, M)
    m = np.tile(np.arange(M), T)
    v = log.pressure.reshape(-1)
    lines = ["trial,time_s,module,pressure_kpa"]
    lines += [f"{trial},{a:.4f},{b},{c:.10g}" for a, b, c in zip(t, m, v)]
    return "\n".join(lines) + "\n"
