"""A hardware surrogate: SYNTHETIC sensor logs from the simulator plus chosen effects.

``foamsim surrogate --protocol validation7 --effects transient,leak --seed 3 --trials 3
--out data.csv`` writes a data set in the measured-log format (``comparisons/logs.py``) for
demos and tests. It is synthetic: no hardware was involved. Every random number comes from
``numpy.random.default_rng(seed)``.

Pipeline per data set (parameters shared by its trials, noise independent per trial):
1. the simulator runs the protocol; with ``leak`` the active module's level really decays in
   the simulator once it has reached a commanded target (``level_hook``): ds/dt = -lambda
   s**leak_exponent until the next command, which starts from the leaked level;
2. the listener's channels (every sensor but 4, the paper's unrecorded sensor 5):
   x = output - its mean over t <= 5 s [sim units];
3. sensor-path effects, deliberately NOT the diagnoser's one-term forms:
   ``hysteresis`` a Prandtl-Ishlinskii operator (5 equally weighted plays, half-widths
   0.2 .. 1.8 x h x range of x); ``relaxation`` a two-term Prony series
   (g1, tau1, g2, tau2); ``gain`` per channel;
4. y = scale x + drift + transient [% of R0], scale = ``scale_factor`` x 100 / (simulated
   output at rest), the paper's processing applied to the simulator; ``drift`` exponential
   (rate, tau) or ``drift_form = "linear"`` (rate t); ``transient`` a bi-exponential pulse
   at every command, peak ``amplitude_pct``, rise ``rise_s``, decay ``decay_s``;
5. noise [% of R0]: white (sd ``noise``) plus AR(1) (stationary sd ``ar_noise``, coefficient
   ``ar_rho``); ``noise = 0`` and ``ar_noise = 0`` give none;
   ``effect_trials`` restricts the effects to some trials (the others get the bare
   simulator): parameters that do not transfer between trials;
6. resistance R = R0_c (1 + y / 100) with per-sensor R0_c = 1000 ohm x U(0.7, 1.3) (the same
   in every trial) times a per-trial U(0.99, 1.01).

A wrong base (test bed (a) of docs/diagnosis.md; ``draw_params``): before step 1 the simulator's
parameters are drawn off the parameter file, from their own stream
``default_rng([seed, BASE_STREAM])`` (so the effects, R0 and noise of a seed are unchanged):
k_internal_min, k_internal_max, k_membrane, A and the sleeve stiffness each x U(lo, hi)
(``param_range``, default (0.7, 1.4)); the compression reading uniformly among
``compressions`` (default all of spring_model.params.COMPRESSIONS); membrane_rest_length x
U(1 - r, 1 + r) (``rest_length_range`` r, default 0.05; a parameter the diagnosis does not
refit). k_internal_min is capped at k_internal_max. The draws are recorded under
``base_params``; ``base_mismatch`` records where the effect-free, noise-free trace of the
drawn parameters differs from the parameter file's (best global scale, t >= 5 s): the RMS per
sensor class and window (comparisons/refit.py) and the largest cell.

An FEM base (test bed (b) of docs/diagnosis.md; ``fem_base``): step 1's simulator output is replaced by
the FEM reference's, run quasi-statically along the protocol's level trajectory (a leak
included; ``comparisons/fem_driven.py``, FEM results from the shared cache, computed when
missing). ``base_mismatch`` is then where the spring model, best refitted, still misses the
effect-free FEM trace (``fem_driven.fem_mismatch``); ``fem_base`` records the FEM states.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from spring_model.errors import InputError

from .effects import NAMES, drift_signal, play, prony
from .logs import logs_csv_text
from .refit import with_params

UNRECORDED_SENSOR = 4
R0_NOMINAL = 1000.0   # [ohm]
BASE_STREAM = 15      # the wrong-base draws' RNG stream: default_rng([seed, BASE_STREAM])
DRAWN_FACTORS = ("k_internal_min", "k_internal_max", "k_membrane", "A", "sleeve_stiffness")

# Seeded-random truth ranges (inside the catalogue's plausible ranges, sized to be visible).
RANGES = {
    "drift": {"rate_pct_per_s": (-0.15, -0.05), "tau_s": (30.0, 300.0)},
    "leak": {"lambda_per_s": (0.006, 0.02)},
    "transient": {"amplitude_pct": (3.0, 8.0), "rise_s": (0.2, 0.5), "decay_s": (1.0, 3.0)},
    "relaxation": {"g1": (0.10, 0.25), "tau1_s": (1.0, 3.0), "g2": (0.05, 0.15),
                   "tau2_s": (5.0, 15.0)},
    "hysteresis": {"h": (0.05, 0.12)},
    "gain": {"sd": (0.15, 0.25)},
}


@dataclass(frozen=True)
class SurrogateSpec:
    effects: tuple = ()
    trials: int = 3
    seed: int = 0
    noise: float = 0.5          # [% of R0] white sd
    ar_noise: float = 0.0       # [% of R0] AR(1) stationary sd
    ar_rho: float = 0.9
    scale_factor: float = 1.0
    drift_form: str = "exponential"
    leak_exponent: float = 1.0
    overrides: tuple = ()       # (("leak", "lambda_per_s", 0.01), ...)
    effect_trials: tuple | None = None   # trials with the effects (None: all); the others
                                         # are the bare simulator (a non-transferring case)
    draw_params: bool = False            # a wrong base (see the module docstring)
    param_range: tuple = (0.7, 1.4)      # factor range of DRAWN_FACTORS
    rest_length_range: float = 0.05      # membrane_rest_length x U(1 - r, 1 + r)
    compressions: tuple = ("vector", "magnitude", "squeeze")   # readings drawn among
    fem_base: bool = False               # the FEM reference as the base (bed (b))
    sample_dt: float = 0.0               # [s] a logger clock of its own (0: the simulator's
    clock_jitter: float = 0.0            # steps): samples every sample_dt from a random
                                         # start in [0, sample_dt), each +- N(0, jitter) [s];
                                         # the resistances (noise included, drawn on the
                                         # simulator's steps) interpolated at those times


def parse_effects(text: str) -> tuple:
    """'none' or a comma-separated list of catalogue names."""
    text = text.strip()
    if text in ("", "none"):
        return ()
    names = tuple(n.strip() for n in text.split(","))
    for n in names:
        if n not in NAMES:
            raise InputError(f"effects {text!r}: unknown effect {n!r}; expected 'none' or "
                             f"a comma-separated list of {', '.join(NAMES)}")
    if len(set(names)) != len(names):
        raise InputError(f"effects {text!r}: an effect is repeated; expected each once")
    return names


def parse_overrides(items) -> tuple:
    """['leak.lambda_per_s=0.01', ...] -> (('leak', 'lambda_per_s', 0.01), ...)."""
    out = []
    for it in items or ():
        try:
            key, val = it.split("=")
            eff, par = key.split(".")
            v = float(val)
        except ValueError:
            raise InputError(f"override {it!r}: expected EFFECT.PARAM=NUMBER") from None
        if eff not in RANGES or (par not in RANGES[eff] and not par.startswith("gain_")):
            raise InputError(f"override {it!r}: unknown parameter; expected one of "
                             + ", ".join(f"{e}.{p}" for e in RANGES for p in RANGES[e]))
        if not np.isfinite(v):
            raise InputError(f"override {it!r}: expected a finite number")
        out.append((eff, par, v))
    return tuple(out)


def draw_truth(spec: SurrogateSpec, channels, rng) -> dict:
    """The effects' true parameters: seeded draws from RANGES, then the overrides."""
    truth = {}
    for e in NAMES:            # fixed order so a seed means the same draw for any subset
        draw = {k: float(rng.uniform(*r)) for k, r in RANGES[e].items()}
        if e == "gain":
            g = np.exp(rng.normal(0.0, draw["sd"], len(channels)))
            draw = {f"gain_{m}_{s}": float(np.clip(v, 0.6, 1.6)) for (m, s), v in
                    zip(channels, g)}
        if e in spec.effects:
            truth[e] = draw
    for eff, par, v in spec.overrides:
        if eff in truth:
            truth[eff][par] = v
    return truth


def draw_base(spec: SurrogateSpec, params) -> tuple:
    """(true Params, record) of a wrong base (``draw_params``), or (params, record) with
    ``drawn`` False."""
    rec = {"drawn": bool(spec.draw_params)}
    if not spec.draw_params:
        return params, rec
    rng = np.random.default_rng([spec.seed, BASE_STREAM])
    lo, hi = spec.param_range
    fac = {n: float(rng.uniform(lo, hi)) for n in DRAWN_FACTORS}
    mode = str(spec.compressions[int(rng.integers(len(spec.compressions)))])
    r = spec.rest_length_range
    mrl_f = float(rng.uniform(1.0 - r, 1.0 + r))
    true = with_params(params, fac, compression=mode,
                       membrane_rest_length=params.module.membrane_rest_length * mrl_f)
    from .refit import param_value
    rec.update({"param_range": list(spec.param_range), "rest_length_range": r,
                "compressions": list(spec.compressions), "factors": fac,
                "membrane_rest_length_factor": mrl_f,
                "compression": mode, "compression_changed": mode != params.sensor.compression,
                "values": {**{n: float(param_value(true, n)) for n in DRAWN_FACTORS},
                           "membrane_rest_length": true.module.membrane_rest_length,
                           "compression": mode},
                "defaults": {**{n: float(param_value(params, n)) for n in DRAWN_FACTORS},
                             "membrane_rest_length": params.module.membrane_rest_length,
                             "compression": params.sensor.compression}})
    return true, rec


def base_mismatch(protocol, params, channels, y_true, t) -> dict:
    """Where the effect-free, noise-free true trace y_true (T, C) [% of R0] differs from the
    parameter file's simulation with the best global scale (least squares, t >= 5 s): RMS
    per sensor class and window and the largest cell."""
    from .refit import mismatch_cells
    from spring_model.protocol import run_protocol
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        _, _, log = run_protocol(protocol, params, keep_positions=False)
    out = np.column_stack([log.output[:, m, j] for m, j in channels])
    d = out - out[t <= 5.0 + 1e-9].mean(axis=0)
    sc = t >= 5.0 - 1e-9
    k = float((d[sc] * y_true[sc]).sum() / max((d[sc] ** 2).sum(), 1e-300))
    r = (y_true - k * d)[sc]
    return {**mismatch_cells(protocol, params, channels, t[sc], r),
            "default_scale_pct_per_unit": k}


def leak_hook(commands, module, lam, exponent, dt):
    """level_hook for ``simulate``: the module is sealed once at its commanded target and
    then leaks ds/dt = -lam s**exponent; the rate step toward the target is overridden."""
    cmds = sorted((tc, tg) for tc, m, tg in commands if m in (module, -1))
    state = {"prev": None, "n": 0, "sealed": True}

    def hook(t, levels):
        lv = levels.copy()
        n = sum(1 for tc, _ in cmds if tc <= t - dt + 1e-9)
        if n != state["n"]:
            state["n"], state["sealed"] = n, False
        if state["sealed"] and n > 0:
            p = state["prev"]
            lv[module] = max(0.0, p - lam * max(p, 0.0) ** exponent * dt)
        elif n > 0 and abs(lv[module] - cmds[n - 1][1]) < 1e-12:
            state["sealed"] = True
        state["prev"] = lv[module]
        return lv

    return hook


def _pi_operator(x, h):
    span = np.ptp(x, axis=0)
    widths = np.linspace(0.2, 1.8, 5)
    return np.mean([play(x, w * h * span) for w in widths], axis=0)


def _transient(t, events, amp, rise, decay):
    out = np.zeros_like(t)
    tp = rise * decay / (decay - rise) * np.log(decay / rise)     # time of the peak
    peak = np.exp(-tp / decay) - np.exp(-tp / rise)
    for te in events:
        u = t - te
        m = u > 0
        out[m] += amp * (np.exp(-u[m] / decay) - np.exp(-u[m] / rise)) / peak
    return out


MAX_TRIALS = 100        # surrogate trials per data set (each a full protocol simulation)


def check_spec(spec: SurrogateSpec, *, limits: bool = True) -> None:
    """Refuse a spec naming the field and the value (InputError); ``limits`` False lifts
    MAX_TRIALS."""
    for name, v in (("noise", spec.noise), ("ar_noise", spec.ar_noise)):
        if not (np.isfinite(v) and v >= 0):
            raise InputError(f"{name} = {v!r}: expected a noise sd >= 0 (% of R0)")
    if not (np.isfinite(spec.ar_rho) and 0 <= spec.ar_rho < 1):
        raise InputError(f"ar_rho = {spec.ar_rho!r}: expected 0 <= rho < 1")
    if spec.trials < 2:
        raise InputError(f"trials = {spec.trials}: expected at least 2")
    if limits and spec.trials > MAX_TRIALS:
        raise InputError(f"trials = {spec.trials}: expected at most {MAX_TRIALS}")
    if spec.seed < 0:
        raise InputError(f"seed = {spec.seed}: expected an integer >= 0")
    if not (np.isfinite(spec.sample_dt) and spec.sample_dt >= 0):
        raise InputError(f"sample_dt = {spec.sample_dt!r}: expected a finite number >= 0 s")
    if not (np.isfinite(spec.clock_jitter) and 0 <= spec.clock_jitter
            and (spec.clock_jitter == 0 or spec.clock_jitter < spec.sample_dt / 6)):
        raise InputError(f"clock_jitter = {spec.clock_jitter!r}: expected 0 <= jitter < "
                         "sample_dt / 6 s (samples in order)")
    if not (np.isfinite(spec.scale_factor) and spec.scale_factor > 0):
        raise InputError(f"scale_factor = {spec.scale_factor!r}: expected a finite number > 0")
    if not (np.isfinite(spec.leak_exponent) and spec.leak_exponent > 0):
        raise InputError(f"leak_exponent = {spec.leak_exponent!r}: expected a finite "
                         "number > 0")
    if spec.drift_form not in ("exponential", "linear"):
        raise InputError(f"drift_form = {spec.drift_form!r}: expected exponential or linear")
    lo, hi = spec.param_range
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo <= hi):
        raise InputError(f"param_range = {lo!r},{hi!r}: expected finite factors "
                         "0 < LO <= HI")
    r = spec.rest_length_range
    if not (np.isfinite(r) and 0 <= r < 1):
        raise InputError(f"rest_length_range = {r!r}: expected 0 <= r < 1")
    from spring_model.params import COMPRESSIONS
    bad_c = [c for c in spec.compressions if c not in COMPRESSIONS]
    if bad_c or not spec.compressions:
        raise InputError(f"compressions {','.join(spec.compressions)!r}: expected a "
                         f"comma-separated subset of {', '.join(COMPRESSIONS)}")
    if spec.fem_base and spec.draw_params:
        raise InputError("fem_base and draw_params: expected one base (the FEM takes no "
                         "spring-model parameters)")
    if spec.effect_trials is not None:
        bad = [k for k in spec.effect_trials if not 0 <= k < spec.trials]
        if bad:
            raise InputError(f"effect_trials {bad[0]}: expected trial ids 0..{spec.trials - 1}")


def make_surrogate(protocol, params, spec: SurrogateSpec, *, limits: bool = True,
                   fem_options: dict | None = None, pressure: bool = False):
    """Returns (csv text, record): the data set and its truth (effects, parameters, R0).
    fem_options: keywords of ``fem_driven.fem_path`` (cache_dir, workers, scheduler,
    progress) for an FEM base. ``pressure``: also every module's pressure sensor, (csv
    text, record, pressure csv text ``trial,time_s,module,pressure_kpa``): the simulated
    gauge pressure on the simulator's steps, no noise (the pneumatic model; refused on the
    spring model, which has no air, and on an FEM base)."""
    if pressure and not params.module.pneumatic:
        raise InputError("surrogate pressure log with [module] model = 'spring': the spring "
                         "model has no air; expected model 'pneumatic'")
    if pressure and spec.fem_base:
        raise InputError("surrogate pressure log with an FEM base: expected the simulator's "
                         "base")
    from spring_model.actuation import simulate
    from spring_model.network import network_for
    from spring_model.protocol import check_protocol
    from spring_model.listener import active_and_facing
    check_spec(spec, limits=limits)
    rng = np.random.default_rng(spec.seed)
    file_params = params
    params, base_rec = draw_base(spec, params)
    layout = check_protocol(protocol)
    s0 = protocol.levels(layout, params)
    net = network_for(layout, params, s0, sleeve=protocol.sleeve)
    L = protocol.listener
    channels = tuple((L, j) for j in range(6) if j != UNRECORDED_SENSOR)
    truth = draw_truth(spec, channels, rng)
    events = tuple(sorted({float(c[0]) for c in protocol.commands}))
    sched = protocol.schedule(layout.n_modules)
    path = None
    if spec.fem_base:
        from . import fem_driven
        path = fem_driven.fem_path(protocol, params, channels, **(fem_options or {}))

    pressures = {}

    def signal(truth):
        hook = None
        if "leak" in truth:
            active, _ = active_and_facing(protocol, net)
            hook = leak_hook(protocol.commands, active, truth["leak"]["lambda_per_s"],
                             spec.leak_exponent, params.actuation.dt)
        if path is not None:              # the FEM along the protocol's levels
            t, lv = fem_driven.level_trajectory(protocol, params, hook)
            out = fem_driven.fem_trace(path, lv[:, path["active"]])
        else:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                log = simulate(net, params, s0, sched, protocol.duration_s, level_hook=hook)
            t = log.time
            out = log.output[:, L, [j for _, j in channels]]
            pressures[bool(truth)] = log.pressure
        o0 = out[t <= 5.0 + 1e-9].mean(axis=0)
        x = out - o0
        if "hysteresis" in truth:
            x = _pi_operator(x, truth["hysteresis"]["h"])
        if "relaxation" in truth:
            r = truth["relaxation"]
            x = prony(x, params.actuation.dt, [(r["g1"], r["tau1_s"]), (r["g2"], r["tau2_s"])])
        if "gain" in truth:
            x = x * np.array([truth["gain"][f"gain_{m}_{s}"] for m, s in channels])[None, :]
        scale = spec.scale_factor * 100.0 / float(o0.mean())
        y = scale * x
        if "drift" in truth:
            d = truth["drift"]
            y = y + (d["rate_pct_per_s"] * t if spec.drift_form == "linear"
                     else drift_signal(t, d["rate_pct_per_s"], d["tau_s"]))[:, None]
        if "transient" in truth:
            tr = truth["transient"]
            y = y + _transient(t, events, tr["amplitude_pct"], tr["rise_s"],
                               tr["decay_s"])[:, None]
        return t, y, scale

    t, y, scale = signal(truth)
    if spec.effect_trials is not None or spec.draw_params or spec.fem_base:
        y_bare = y if not truth else signal({})[1]
    r0 = R0_NOMINAL * rng.uniform(0.7, 1.3, len(channels))
    trials = tuple(range(spec.trials))
    res = {}
    for k in trials:
        yk = y if spec.effect_trials is None or k in spec.effect_trials else y_bare
        n = spec.noise * rng.standard_normal(y.shape)
        if spec.ar_noise > 0:
            e = rng.standard_normal(y.shape) * spec.ar_noise * np.sqrt(1 - spec.ar_rho ** 2)
            a = np.empty_like(e)
            a[0] = rng.standard_normal(len(channels)) * spec.ar_noise
            for i in range(1, len(e)):
                a[i] = spec.ar_rho * a[i - 1] + e[i]
            n = n + a
        R = r0 * rng.uniform(0.99, 1.01) * (1.0 + (yk + n) / 100.0)
        if not (R > 0).all():
            raise InputError("surrogate: an effect or noise drives a resistance <= 0; expected "
                             "smaller effect parameters or noise")
        res[k] = R
    times = t
    if spec.sample_dt > 0:               # the logger's clock: resampled, its own stream
        crng = np.random.default_rng([spec.seed, 32])
        times = {}
        for k in trials:
            tk = crng.uniform(0.0, spec.sample_dt) + spec.sample_dt * np.arange(
                int(t[-1] / spec.sample_dt) + 1)
            tk = tk + spec.clock_jitter * crng.standard_normal(len(tk))
            tk = np.unique(tk[(tk >= t[0]) & (tk <= t[-1])])    # in order, no repeat
            times[k] = tk
            res[k] = np.column_stack([np.interp(tk, t, res[k][:, c])
                                      for c in range(len(channels))])
    text = logs_csv_text(trials, times, channels, res)
    rec = {"synthetic": True, "protocol": protocol.name, "effects": list(truth),
           "truth": truth, "seed": spec.seed, "trials": spec.trials,
           "noise_white_pct": spec.noise, "noise_ar1_pct": spec.ar_noise,
           "ar_rho": spec.ar_rho, "scale_pct_per_unit": scale, "drift_form": spec.drift_form,
           "leak_exponent": spec.leak_exponent,
           "effect_trials": (list(spec.effect_trials) if spec.effect_trials is not None
                             else list(trials)),
           "R0_ohm": {f"{m}_{s}": float(v) for (m, s), v in zip(channels, r0)},
           "channels": [list(c) for c in channels], "base_params": base_rec}
    if spec.draw_params:
        rec["base_mismatch"] = base_mismatch(protocol, file_params, channels, y_bare, t)
    if path is not None:
        rec["base_mismatch"] = fem_driven.fem_mismatch(protocol, file_params, channels,
                                                       y_bare, t)
        rec["fem_base"] = {k: (v.tolist() if isinstance(v, np.ndarray) else v)
                           for k, v in path.items()}
    if not pressure:
        return text, rec
    lines = ["trial,time_s,module,pressure_kpa"]
    for k in trials:
        with_effects = spec.effect_trials is None or k in spec.effect_trials
        pk = pressures[bool(truth) and with_effects]
        for i, tt in enumerate(t):
            lines += [f"{k},{tt:.4f},{m},{v:.10g}" for m, v in enumerate(pk[i])]
    return text, rec, "\n".join(lines) + "\n"
