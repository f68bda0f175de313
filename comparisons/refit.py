"""Refittable simulator parameters and the structural remainder, for ``diagnose`` when the
simulator itself is off.

Refittable parameters (``REFIT_PARAMS``), each as a factor f on its value in the parameter
file (fit bounds FACTOR_BOUNDS), plus the compression reading of Eq. (1) as a discrete choice:

- ``k_internal_min``, ``k_internal_max`` ([module], N/mm), ``k_membrane`` ([module], N/mm),
  ``sleeve_stiffness`` ([sleeve] stiffness, N/mm; only when the protocol has a sleeve), and on
  the pneumatic model ``k_bend`` ([module], N mm/rad) in place of the internal springs'
  (``MECHANICAL_BY_MODEL``): mechanical, they change the trajectory. The traces are expanded to second order in
  theta = log f around the parameter file (diagonal: no cross terms), from central finite
  differences at theta = +-FD_STEP (exact at those points), i.e. 1 + 2 x 4 simulations of the protocol (cached per
  protocol, parameters and channels within a process);
- ``A`` ([sensor] A): Eq. (1) is exactly linear in A on a fixed trajectory,
  output = |stretch| + A x compression part, so A is exact (f = exp(theta));
- ``compression`` ([sensor] compression, one of spring_model.params.COMPRESSIONS): the
  compression part of each reading is evaluated on the same trajectories (the reading does
  not change the mechanics), so a changed reading is exact too (up to the expansion of the
  mechanical parameters).

Not refittable (deliberately): r_min, r_max, membrane_rest_length, the rates, the weighting,
the attachment; a mismatch there is left to the structural remainder.

Sensor classes (``sensor_classes``) of a channel (module m, sensor j) for the protocol's
active module a (that of the first command): ``facing`` (the node is shared with a),
``neighbours`` (shared with a module touching a), ``active`` (a sensor of a itself), ``free``
(nothing attached, or a module not touching a).
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from spring_model.params import COMPRESSIONS

from .windows import windows_for

MECHANICAL = ("k_internal_min", "k_internal_max", "k_membrane", "sleeve_stiffness", "k_bend")
# per module model, the mechanical parameters that act on it (the pneumatic model has no
# internal springs; the spring model no wall bending)
MECHANICAL_BY_MODEL = {"spring": ("k_internal_min", "k_internal_max", "k_membrane",
                                  "sleeve_stiffness"),
                       "pneumatic": ("k_membrane", "sleeve_stiffness", "k_bend")}
REFIT_PARAMS = (*MECHANICAL, "A", "compression")
FD_STEP = 0.3                                   # theta = log f step of the finite differences
                                                # (x1.35 / x0.74: the drawn range of bed (a))
FACTOR_BOUNDS = (0.5, 2.0)                      # fit bounds of every factor f
CLASSES = ("facing", "neighbours", "active", "free")
CLASS_PHRASE = {"facing": "facing sensor", "neighbours": "sensors facing the active "
                "module's neighbours", "active": "active module's sensors",
                "free": "free sensors"}
WINDOW_PHRASE = {"baseline": "at baseline", "inflating": "during inflation",
                 "hold": "in the hold", "deflating": "during deflation",
                 "late": "after deflation"}


def param_value(params, name):
    if name == "sleeve_stiffness":
        return params.sleeve.stiffness
    if name == "A":
        return params.sensor.A
    if name == "compression":
        return params.sensor.compression
    return getattr(params.module, name)


def with_params(params, factors: dict, compression: str | None = None,
                membrane_rest_length: float | None = None):
    """A copy of ``params`` with each named value times its factor (REFIT_PARAMS names),
    the compression reading and the membrane rest length [mm] replaced when given;
    k_internal_min is capped at k_internal_max (k_i rises with level)."""
    mod, sen, slv = {}, {}, {}
    for n, f in factors.items():
        v = param_value(params, n) * float(f)
        if n == "sleeve_stiffness":
            slv["stiffness"] = v
        elif n == "A":
            sen["A"] = v
        else:
            mod[n] = v
    if membrane_rest_length is not None:
        mod["membrane_rest_length"] = float(membrane_rest_length)
    if compression is not None:
        sen["compression"] = compression
    kmin = mod.get("k_internal_min", params.module.k_internal_min)
    kmax = mod.get("k_internal_max", params.module.k_internal_max)
    if kmin > kmax:
        mod["k_internal_min"] = kmax
    ch = {}
    if mod:
        ch["module"] = mod
    if sen:
        ch["sensor"] = sen
    if slv:
        ch["sleeve"] = slv
    return params.replace(**ch) if ch else params


def parts_trace(protocol, params, channels):
    """Simulate the protocol; returns (t (T,), stretch (T, C), {reading: compression part at
    A = 1 (T, C)}, levels (T, M)) for the channels (module, sensor), with the parameter
    file's weighting; output = stretch + A x part[reading]. The time loop is
    spring_model.actuation.simulate's (same rate steps, warm-started solves, the same
    schedule semantics) without its per-step sensor log; Eq. (1)'s parts come from
    spring_model.sensors.sensor_parts (every weighting; one is used)."""
    from spring_model.actuation import check_steps, level_steps
    from spring_model.network import network_for
    from spring_model.protocol import check_protocol
    from spring_model.sensors import sensor_parts
    from spring_model.solvers import FastSolver
    from spring_model.equilibrium import solve_equilibrium
    layout = check_protocol(protocol)
    lv = protocol.levels(layout, params).astype(float)
    net = network_for(layout, params, lv, sleeve=protocol.sleeve)
    sched = protocol.schedule(layout.n_modules)
    dt = params.actuation.dt
    n_steps = check_steps(protocol.duration_s, dt, layout.n_modules)
    mm = np.array([m for m, _ in channels])
    jj = np.array([j for _, j in channels])
    ws = FastSolver(net)
    S, C, L, ts = [], {c: [] for c in COMPRESSIONS}, [], []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        res = solve_equilibrium(net, lv, params, workspace=ws)
        for k, t, lv in level_steps(lv, sched, n_steps, params):
            if k > 0:
                res = solve_equilibrium(net, lv, params, x0=res.x, workspace=ws,
                                        boundary_active=res.boundary_active)
            st, cp = sensor_parts(res.x, net, lv, params)
            S.append(st[params.sensor.weighting][mm, jj])
            for c in COMPRESSIONS:
                C[c].append(cp[c][mm, jj])
            ts.append(t)
            L.append(lv)
    return np.array(ts), np.array(S), {c: np.array(v) for c, v in C.items()}, np.array(L)


@dataclass(frozen=True)
class Sensitivity:
    """Second-order expansion of the raw traces in theta = log f of the mechanical
    parameters ``names`` (K,) around the parameter file. S0 (T, C) stretch; C0[reading]
    (T, C) compression part at A = 1; gS, hS (K, T, C) first and second derivatives of the
    stretch in theta; gC[reading], hC[reading] likewise; A0, mode0 the file's A and reading;
    refittable: the names a diagnosis may refit (mechanical ones, A when A0 > 0,
    compression)."""
    names: tuple
    t: np.ndarray
    S0: np.ndarray
    C0: dict
    gS: np.ndarray
    hS: np.ndarray
    gC: dict
    hC: dict
    A0: float
    mode0: str
    refittable: tuple
    seconds: float

    def raw(self, theta: dict, mode: str | None = None):
        """(T, C) Eq. (1) output for {name: theta} (mechanical names and ``A``), reading
        ``mode`` (None: the file's)."""
        mode = mode or self.mode0
        S = self.S0.copy()
        Cm = self.C0[mode].copy()
        for i, n in enumerate(self.names):
            th = theta.get(n)
            if th is None or th == 0:
                continue
            S += th * self.gS[i] + 0.5 * th * th * self.hS[i]
            Cm += th * self.gC[mode][i] + 0.5 * th * th * self.hC[mode][i]
        A = self.A0 * math.exp(theta.get("A", 0.0))
        return S + A * Cm


_CACHE: dict = {}


def sensitivity(protocol, params, channels, progress=None) -> Sensitivity:
    """The expansion (see ``Sensitivity``), cached per (protocol, parameters, channels) in
    this process: 1 + 2 K simulations of the protocol."""
    import time
    key = (repr(protocol), repr(params), tuple(channels))
    if key in _CACHE:
        return _CACHE[key]
    t0 = time.perf_counter()
    names = tuple(n for n in MECHANICAL_BY_MODEL[params.module.model]
                  if n != "sleeve_stiffness" or protocol.sleeve)
    t, S0, C0, _ = parts_trace(protocol, params, channels)
    K = len(names)
    gS = np.zeros((K,) + S0.shape)
    hS = np.zeros_like(gS)
    gC = {c: np.zeros_like(gS) for c in COMPRESSIONS}
    hC = {c: np.zeros_like(gS) for c in COMPRESSIONS}
    h = FD_STEP
    for i, n in enumerate(names):
        if progress is not None:
            progress("diagnose sensitivities", i, K, n)
        _, Sp, Cp, _ = parts_trace(protocol, with_params(params, {n: math.exp(h)}), channels)
        _, Sm, Cm, _ = parts_trace(protocol, with_params(params, {n: math.exp(-h)}), channels)
        gS[i] = (Sp - Sm) / (2 * h)
        hS[i] = (Sp - 2 * S0 + Sm) / h ** 2
        for c in COMPRESSIONS:
            gC[c][i] = (Cp[c] - Cm[c]) / (2 * h)
            hC[c][i] = (Cp[c] - 2 * C0[c] + Cm[c]) / h ** 2
    A0 = float(params.sensor.A)
    refit = names + (("A",) if A0 > 0 else ()) + ("compression",)
    out = Sensitivity(names, t, S0, C0, gS, hS, gC, hC, A0, params.sensor.compression,
                      refit, time.perf_counter() - t0)
    _CACHE[key] = out
    return out


def sensor_classes(protocol, params, channels) -> dict:
    """{(module, sensor): class} (see the module docstring)."""
    from spring_model.network import network_for
    from spring_model.protocol import check_protocol
    layout = check_protocol(protocol)
    net = network_for(layout, params, protocol.levels(layout, params), sleeve=protocol.sleeve)
    a = int(protocol.commands[0][1]) if protocol.commands else -1
    touch = set(int(b) for b in net.neighbour[a] if b >= 0) if a >= 0 else set()
    out = {}
    for m, j in channels:
        b = int(net.neighbour[m, j])
        if a >= 0 and m == a:
            out[(m, j)] = "active"
        elif a >= 0 and b == a:
            out[(m, j)] = "facing"
        elif b >= 0 and b in touch:
            out[(m, j)] = "neighbours"
        else:
            out[(m, j)] = "free"
    return out


def cell_ms(t, ch, r, classes_of_channel, windows) -> dict:
    """{(class, window): (sum of r**2, count)} over samples at times t with channel index
    ch, r the residuals; classes_of_channel[c] the class of channel c."""
    out = {}
    cls = np.array([classes_of_channel[c] for c in range(len(classes_of_channel))])
    for name, t0, t1 in windows:
        inw = (t >= t0 - 1e-9) & ((t < t1 - 1e-9) if math.isfinite(t1) else True)
        for k in CLASSES:
            m = inw & (cls[ch] == k)
            if m.any():
                out[(k, name)] = (float(r[m] @ r[m]), int(m.sum()))
    return out


def mismatch_cells(protocol, params, channels, t_scored, r) -> dict:
    """Where a residual r (T', C) [% of R0] at times t_scored (T',) lies: its RMS per sensor
    class and window, the largest cell (``where``), the overall RMS and the classes."""
    cls = sensor_classes(protocol, params, channels)
    C = len(channels)
    cells = cell_ms(np.repeat(t_scored, C), np.tile(np.arange(C), len(t_scored)),
                    r.reshape(-1), [cls[c] for c in channels], windows_for(protocol))
    rms = {f"{c}/{w}": math.sqrt(s / n) for (c, w), (s, n) in cells.items()}
    top = max(rms, key=rms.get)
    return {"rms_pct_of_R0": rms, "where": {"class": top.split("/")[0],
                                            "window": top.split("/")[1],
                                            "rms_pct_of_R0": rms[top]},
            "overall_rms_pct_of_R0": float(np.sqrt(np.mean(r ** 2))),
            "sensor_classes": {f"{m}_{j}": cls[(m, j)] for m, j in channels}}


def finding_text(cls, window, value_pct):
    return (f"{CLASS_PHRASE.get(cls, cls)} {WINDOW_PHRASE.get(window, 'in ' + window)}: "
            f"{value_pct:.2g} % of R0 unexplained")
