"""FEM-driven sensor traces: a protocol run quasi-statically through the FEM reference
(test bed (b) of docs/diagnosis.md).

The traces a Foambot would log if it were the FEM reference rather than the spring model:
``foamsim surrogate --fem-base`` builds its logs on them, and ``diagnose`` is then asked to
explain them with the spring model. Supported protocols are those of the validation
sequence's shape: the hex7 cluster in the sleeve, every module initialised at one level
(within LEVEL_TOL of IDLE_LEVEL) and every command on one active module. The FEM has no
time: it is solved at the active module's levels ACTIVE_GRID with every other module at
IDLE_LEVEL and the sleeve at rest at the all-IDLE_LEVEL state (the spring model's
``network_for(initial levels)``), mesh size H_MM; each channel's Eq. (1) output on FEM
forces (``quantities.fem_output``: edge tensions from the hoop forces, A max(q, 0) with the
FEM's normal squeeze q, the parameter file's A and weighting) is interpolated in the active
level (PCHIP) along the level trajectory of the protocol (the rate steps of
``spring_model.actuation``, a leak hook included). The run starts at the initial levels, as
``simulate`` does. The idle modules sit at 0.5, the protocol's initial level is 0.502
(3.5 s at 3.3 mm/s over 23 mm): 0.05 mm of radius, well inside the FEM's discretisation
error at H_MM; it lets the states share the result cache with ``compare``'s
``one_neighbour`` family.

Interpolation error (recorded): PCHIP on every other grid level, evaluated at the levels
left out, against the FEM there (an upper estimate: the full grid's spacing is half).

Where the structural mismatch lies (the truth of bed (b), ``fem_mismatch``): the sensor class
and window of the largest noise-free residual after the best refit of the spring model to
the effect-free FEM traces: every refittable parameter of ``comparisons/refit.py`` (the
diagnosis's own second-order expansion, factor bounds FACTOR_BOUNDS) and a global scale,
for each compression reading, by least squares over t >= 5 s; the best reading wins.
"""
from __future__ import annotations

import math

import numpy as np

from spring_model.errors import InputError

ACTIVE_GRID = (0.0, 0.125, 0.25, 0.375, 0.5, 0.625, 0.75, 0.875, 1.0)
IDLE_LEVEL = 0.5
LEVEL_TOL = 0.01
H_MM = 1.0


def check_fem_protocol(protocol) -> int:
    """The active module of a protocol the FEM base supports (module docstring), else
    InputError naming what differs."""
    from spring_model.params import load_params
    from spring_model.protocol import check_protocol
    layout = check_protocol(protocol)
    name = f"protocol {protocol.name}"
    if protocol.layout != "hex7" or protocol.centres is not None or not protocol.sleeve:
        raise InputError(f"{name}: layout {protocol.layout!r}, sleeve {protocol.sleeve}: "
                         "the FEM base expects the hex7 cluster in the sleeve")
    s0 = protocol.levels(layout, load_params(None))
    if np.ptp(s0) > 0 or abs(float(s0[0]) - IDLE_LEVEL) > LEVEL_TOL:
        raise InputError(f"{name}: initial levels {np.unique(s0).round(4).tolist()}: the FEM "
                         f"base expects every module at {IDLE_LEVEL} +- {LEVEL_TOL}")
    mods = {int(m) for _, m, _ in protocol.commands}
    if len(mods) != 1 or -1 in mods:
        raise InputError(f"{name}: commands on modules {sorted(mods)}: the FEM base expects "
                         "every command on one active module")
    return mods.pop()


def path_configs(active: int) -> list:
    """[(active level, Config)] of the FEM states; the levels shared with ``compare``'s
    envelope use its configurations (and so its cached results)."""
    from .bound.configs import NEIGHBOUR_LEVELS, Config
    rest = (IDLE_LEVEL,) * 7
    out = []
    for s in ACTIVE_GRID:
        lv = [IDLE_LEVEL] * 7
        lv[active] = s
        if s == IDLE_LEVEL:
            c = Config(f"uniform_{s:.1f}_sleeve", "uniform", "hex7", rest, True)
        elif active == 1 and s in NEIGHBOUR_LEVELS:
            c = Config(f"one_neighbour_{s:.2f}", "one_neighbour", "hex7", tuple(lv), True,
                       sleeve_rest=rest)
        else:
            c = Config(f"fem_base_m{active}_{s:.3f}", "fem_base", "hex7", tuple(lv), True,
                       sleeve_rest=rest)
        out.append((s, c))
    return out


def fem_outputs(records: list, channels, params) -> np.ndarray:
    """(K, C) Eq. (1) outputs on FEM forces of the channels (module, sensor), one row per
    FEM record."""
    from .bound.quantities import fem_arrays, fem_output
    rows = []
    for rec in records:
        a = fem_arrays(rec)
        o = fem_output(a["hoop_force"], a["squeeze_force"], a["position"], params.sensor)
        rows.append([o[m, j] for m, j in channels])
    return np.array(rows, float)


def interpolation_check(levels, outputs) -> dict:
    """PCHIP through every other level, at the levels left out: max and RMS |error| (in
    simulator units and relative to the outputs' range)."""
    from scipy.interpolate import PchipInterpolator
    lv = np.asarray(levels)
    even = np.arange(0, len(lv), 2)
    odd = np.arange(1, len(lv), 2)
    f = PchipInterpolator(lv[even], outputs[even], axis=0)
    err = f(lv[odd]) - outputs[odd]
    span = float(np.ptp(outputs))
    return {"levels_left_out": lv[odd].tolist(), "max_abs": float(np.abs(err).max()),
            "rms": float(np.sqrt(np.mean(err ** 2))),
            "max_relative_to_range": float(np.abs(err).max() / span) if span > 0 else 0.0}


def level_trajectory(protocol, params, level_hook=None) -> tuple:
    """(t (T,), levels (T, M)): the protocol's levels over time, step for step as
    ``spring_model.actuation.simulate`` moves them (no mechanics)."""
    from spring_model.actuation import check_steps, level_steps
    from spring_model.protocol import check_protocol
    layout = check_protocol(protocol)
    n = check_steps(protocol.duration_s, params.actuation.dt, layout.n_modules)
    steps = list(level_steps(protocol.levels(layout, params).astype(float),
                             protocol.schedule(layout.n_modules), n, params, level_hook))
    return np.array([t for _, t, _ in steps]), np.array([lv for _, _, lv in steps])


def fem_path(protocol, params, channels, *, cache_dir=None, workers=1, scheduler=None,
             progress=None) -> dict:
    """The FEM states of the protocol (``path_configs``) through the shared FEM result cache
    (computing the missing ones as Dask tasks); returns {"active", "levels" (K,), "outputs"
    (K, C), "config_ids", "computed", "cached", "code_version", "h", "interpolation"}.
    Raises ConvergenceError when an FEM state has no verified equilibrium."""
    from spring_model.errors import ConvergenceError
    from spring_model.params import default_params_text
    from .bound.fem_sweep import run_sweep
    active = check_fem_protocol(protocol)
    pairs = path_configs(active)
    # the FEM reads no spring parameter; the cache key is that of compare's default runs
    sw = run_sweep([c for _, c in pairs], h=H_MM, params_text=default_params_text(),
                   cache_dir=cache_dir, workers=workers, scheduler=scheduler,
                   progress=progress)
    if sw["failed"]:
        cid, msg = next(iter(sw["failed"].items()))
        err = ConvergenceError if cid in sw["no_equilibrium"] else RuntimeError
        raise err(f"FEM base: state {cid} failed: {msg}")
    recs = [sw["records"][c.id] for _, c in pairs]
    levels = np.array([s for s, _ in pairs])
    outs = fem_outputs(recs, channels, params)
    return {"active": active, "levels": levels, "outputs": outs,
            "config_ids": [c.id for _, c in pairs], "computed": sw["computed"],
            "cached": sw["cached"], "code_version": sw["code_version"], "h": H_MM,
            "interpolation": interpolation_check(levels, outs)}


def fem_trace(path: dict, level_active) -> np.ndarray:
    """(T, C) FEM-driven outputs along the active module's levels (T,)."""
    from scipy.interpolate import PchipInterpolator
    f = PchipInterpolator(path["levels"], path["outputs"], axis=0)
    return f(np.clip(level_active, 0.0, 1.0))


def fem_mismatch(protocol, params, channels, y_true, t) -> dict:
    """Where the effect-free, noise-free FEM-driven trace y_true (T, C) [% of R0] differs
    from the spring model after its best refit (module docstring): the RMS per sensor class
    and window, the largest cell, and the refit."""
    from scipy.optimize import least_squares
    from .refit import COMPRESSIONS, FACTOR_BOUNDS, mismatch_cells, sensitivity
    sens = sensitivity(protocol, params, channels)
    if sens.t.shape != t.shape or not np.allclose(sens.t, t):
        raise ValueError("fem_mismatch: the trace's time grid is not the simulator's")
    names = [n for n in sens.refittable if n != "compression"]
    sc = t >= 5.0 - 1e-9
    rest = t <= 5.0 + 1e-9
    lo, hi = math.log(FACTOR_BOUNDS[0]), math.log(FACTOR_BOUNDS[1])
    best = None
    for mode in COMPRESSIONS:
        def model(x, mode=mode):
            raw = sens.raw(dict(zip(names, x[1:])), mode)
            return x[0] * (raw - raw[rest].mean(axis=0))

        def resid(x):
            return (model(x) - y_true)[sc].ravel()
        d0 = model(np.r_[1.0, np.zeros(len(names))])[sc]
        k0 = float((d0 * y_true[sc]).sum() / max((d0 ** 2).sum(), 1e-300))
        x0 = np.r_[k0, np.zeros(len(names))]
        r = least_squares(resid, x0, bounds=([-np.inf] + [lo] * len(names),
                                             [np.inf] + [hi] * len(names)),
                          x_scale="jac", diff_step=1e-4, max_nfev=400)
        if best is None or r.cost < best[0].cost:
            best = (r, mode, model)
    r, mode, model = best
    res = (y_true - model(r.x))[sc]
    return {**mismatch_cells(protocol, params, channels, t[sc], res),
            "trace_rms_pct_of_R0": float(np.sqrt(np.mean(y_true[sc] ** 2))),
            "refit": {"compression": mode, "scale_pct_per_unit": float(r.x[0]),
                      "factors": {n: float(math.exp(v)) for n, v in zip(names, r.x[1:])}}}
