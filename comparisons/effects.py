"""The effect catalogue: unmodelled hardware effects as transforms of the simulated signal.

The model of a measured channel c (module, sensor) in % of R0 is

    y_c(t) = N[ scale * gain_c * R( H( d_c(t) + leak_c(t) ) ) + drift(t) + transient(t) ]

with d_c the simulator's output minus its mean over t <= 5 s (simulator units; with the
diagnosis's structural term, d_c + q_c / scale, the corrected output, ``predict``'s
``pre``), ``scale``
the global % of R0 per simulator unit, and N[.] the hardware normalisation (subtract the
mean over t <= 5 s, as R0 is taken there; second-order terms of dividing by R0 are ignored).
Each effect below is off (the identity) when absent. Parameters, units and the plausible
ranges (the fit bounds are these ranges, a little wider where stated):

- ``drift`` (polymer relaxation of the sensors themselves; the same on every channel,
  present from t = 0 whatever the modules do):
  drift(t) = rate * tau * (1 - exp(-t / tau)); ``rate_pct_per_s`` in [-1, 1] % of R0 / s
  (the initial slope), ``tau_s`` in [5, 5000] s (tau -> inf is a linear drift).
- ``leak`` (the active module loses air once sealed, at a rate growing with its pressure,
  taken proportional to its level): after the active module has reached a commanded
  target it is sealed and ds/dt = -lambda s until the next command, which then starts
  from the leaked level at the usual rate. leak_c(t) = f_c(s_leak(t)) - f_c(s_sim(t)),
  with f_c the channel's simulated output as a function of the active module's level,
  read off the simulation's own ramp (so each sensor follows its simulated sensitivity,
  sign and nonlinearity included). ``lambda_per_s`` in [0, 0.05] 1/s.
  Limitation: only the active module (the first command's) leaks; modules that stay at
  their initial level are taken as sealed in equilibrium (a slow loss there would look
  like ``drift`` at the listener).
- ``transient`` (a brief resistance increase at every event, inflation or deflation, on
  every sensor): sum over command times t_e of A (u / tau) exp(1 - u / tau), u = t - t_e > 0
  (peak A at u = tau); ``amplitude_pct`` in [0, 50] % of R0, ``tau_s`` in [0.2, 5] s.
- ``relaxation`` (viscoelastic overshoot on loading, undershoot on unloading; a one-term
  Prony series of the strain-to-resistance path): R(x) = x + g (x - L_tau x), L_tau the
  first-order low-pass (exact for a signal held over each sample, at rest at t = 0), so
  a unit step response is 1 + g exp(-(n + 1) dt / tau) n samples after the step: an
  overshoot of ~g relaxing to 1 with time constant tau; ``g`` in [0, 1],
  ``tau_s`` in [0.5, 30] s.
- ``hysteresis`` (rate-independent memory): a play operator of half-width w_c = h * (range
  of d_c over the run): H(x) = min(x + w, max(x - w, H_prev)), at rest at t = 0, so the
  unloading branch lies 2 w above the loading branch at equal simulated signal;
  ``h`` in [0, 0.3].
- ``gain`` (per-channel deviations around the global scale, e.g. manufacturing;
  normalising by R0 cannot remove them): ``gain_<module>_<sensor>`` in [0.3, 3], one per
  recorded channel, with a Gaussian prior of sd ``GAIN_PRIOR_SD`` = 0.3 around 1 (the fit
  adds (gain - 1) / 0.3 * noise as residuals, shrinking toward 1).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

R0_SECONDS = 5.0
GAIN_PRIOR_SD = 0.3
NAMES = ("drift", "leak", "transient", "relaxation", "hysteresis", "gain")
LEAK_GRID = np.concatenate([[0.0], np.geomspace(2e-4, 0.06, 60)])   # [1/s] lookup grid


@dataclass(frozen=True)
class SimBase:
    """What the effects transform. t : (T,) [s] uniform, step dt; d : (T, C) simulated
    output minus its mean over t <= 5 s [sim units]; channels : C (module, sensor);
    events : command times [s]; leak_table : (J, T, C) leak_c(t) for lambda = LEAK_GRID[j];
    level : (T,) the active module's simulated level and leak_levels : (J, T) its leaked
    levels for LEAK_GRID (None without a ramp), to rebuild the table for another output."""
    t: np.ndarray
    d: np.ndarray
    channels: tuple
    events: tuple
    leak_table: np.ndarray
    dt: float
    level: np.ndarray | None = None
    leak_levels: np.ndarray | None = None
    leak_out: np.ndarray | None = None    # (T, C) output the leak is read off instead of
                                          # leak_table (a refitted base); None: the table

    @property
    def rest(self):
        return self.t <= R0_SECONDS + 1e-9


@dataclass(frozen=True)
class Effect:
    """names : parameter names; lower/upper : fit bounds; starts : initial guesses (tried
    in turn); signed : index of a parameter whose sign must agree across folds, or None."""
    name: str
    names: tuple
    lower: tuple
    upper: tuple
    starts: tuple
    signed: int | None = None


def catalogue(channels) -> dict:
    """Every effect for the recorded channels (gain has one parameter per channel)."""
    gnames = tuple(f"gain_{m}_{s}" for m, s in channels)
    C = len(channels)
    return {
        "drift": Effect("drift", ("rate_pct_per_s", "tau_s"), (-1.0, 5.0), (1.0, 5000.0),
                        ((0.0, 30.0), (0.0, 1000.0)), signed=0),
        "leak": Effect("leak", ("lambda_per_s",), (0.0,), (0.05,), ((0.005,), (0.02,))),
        "transient": Effect("transient", ("amplitude_pct", "tau_s"), (0.0, 0.2), (50.0, 5.0),
                            ((2.0, 0.6), (2.0, 2.0))),
        "relaxation": Effect("relaxation", ("g", "tau_s"), (0.0, 0.5), (1.0, 30.0),
                             ((0.1, 2.0), (0.1, 8.0))),
        "hysteresis": Effect("hysteresis", ("h",), (0.0,), (0.3,), ((0.03,), (0.1,))),
        "gain": Effect("gain", gnames, (0.3,) * C, (3.0,) * C, ((1.0,) * C,)),
    }


# --- the transforms (pure functions of arrays) ---------------------------------------

def drift_signal(t, rate, tau):
    """(T,) [% of R0]: rate tau (1 - exp(-t / tau))."""
    return rate * tau * -np.expm1(-t / tau)


def transient_signal(t, events, amplitude, tau):
    """(T,) [% of R0]: an alpha pulse of peak ``amplitude`` at tau after every event."""
    out = np.zeros_like(t)
    for te in events:
        u = (t - te) / tau
        m = u > 0
        out[m] += amplitude * u[m] * np.exp(1.0 - u[m])
    return out


def lowpass(x, dt, tau):
    """First-order low-pass of x (T, C) along time, at rest (= x[0]) at t = 0; exact for a
    signal held over each step: y_k = a y_(k-1) + (1 - a) x_k, a = exp(-dt / tau)."""
    a = np.exp(-dt / tau)
    zi = (a * x[0])[None, :]
    y, _ = lfilter([1.0 - a], [1.0, -a], x, axis=0, zi=zi)
    return y


def prony(x, dt, terms):
    """Prony-series response: x + sum_i g_i (x - L_tau_i x); terms = [(g, tau), ...]."""
    y = x.copy()
    for g, tau in terms:
        y = y + g * (x - lowpass(x, dt, tau))
    return y


def play(x, width):
    """Play (backlash) operator along time of x (T, C), half-width width (C,), p_0 = x_0:
    p_k = clamp(p_(k-1), x_k - w, x_k + w). A composition of clamps is a clamp, so the
    recursion is a prefix scan over (lo, hi) pairs (log2 T vector steps instead of T Python
    steps); min and max round nothing, so the result equals the plain loop bit for bit."""
    lo, hi = x - width, x + width
    lo[0] = hi[0] = x[0]                   # step 0: the constant map onto x_0
    s = 1
    while s < len(x):
        # (lo_k, hi_k) becomes the composition of the 2s maps ending at k: the s ending at
        # k (a clamp to [lo_k, hi_k]) applied to the ends of the s ending at k - s
        lo_new = np.minimum(hi[s:], np.maximum(lo[s:], lo[:-s]))
        hi[s:] = np.minimum(hi[s:], np.maximum(lo[s:], hi[:-s]))
        lo[s:] = lo_new
        s *= 2
    return lo


def _grid_bracket(lam):
    """(j, w): lambda clipped to LEAK_GRID lies at (1 - w) g[j] + w g[j + 1]."""
    g = LEAK_GRID
    lam = float(np.clip(lam, 0.0, g[-1]))
    j = int(np.clip(np.searchsorted(g, lam) - 1, 0, len(g) - 2))
    return j, (lam - g[j]) / (g[j + 1] - g[j])


def leak_signal(base: SimBase, lam):
    """(T, C) leak_c(t) by linear interpolation of the precomputed table in lambda."""
    j, w = _grid_bracket(lam)
    if base.leak_out is not None:       # the same rows of leak_table_for, only these two
        two = leak_table_for(base.level, base.leak_levels[j:j + 2], base.leak_out)
        return (1 - w) * two[0] + w * two[1]
    return (1 - w) * base.leak_table[j] + w * base.leak_table[j + 1]


def leak_level(base: SimBase, lam):
    """(T,) the active module's leaked level for lambda, interpolated on LEAK_GRID as
    ``leak_signal`` does; the simulated level when there is no ramp."""
    if base.leak_levels is None:
        return base.level
    j, w = _grid_bracket(lam)
    return (1 - w) * base.leak_levels[j] + w * base.leak_levels[j + 1]


def predict(base: SimBase, scale, effects: dict, cat: dict, pre=None):
    """Model (T, C) in % of R0 for ``effects`` = {name: parameter vector} (see the module
    docstring for the order in which they act). ``pre`` (T, C) [sim units]: a correction
    added to the simulated output before the sensor path (the hardware's output is
    d + leak + pre; the play's width stays h x range of d)."""
    x = base.d
    if "leak" in effects:
        x = x + leak_signal(base, effects["leak"][0])
    if pre is not None:
        x = x + pre
    if "hysteresis" in effects:
        x = play(x, hysteresis_width(base, effects["hysteresis"][0]))
    return after_play(base, scale, effects, x)


def hysteresis_width(base: SimBase, h):
    """(C,) the play's half-width h x (range of d_c over the run)."""
    return h * np.ptp(base.d, axis=0)


def after_play(base: SimBase, scale, effects: dict, x):
    """The sensor path after the play: relaxation, gain, scale, drift, transient, N[.]."""
    if "relaxation" in effects:
        g, tau = effects["relaxation"]
        x = prony(x, base.dt, [(g, tau)])
    if "gain" in effects:
        x = x * np.asarray(effects["gain"])[None, :]
    y = scale * x
    add = np.zeros_like(base.t)
    if "drift" in effects:
        add = add + drift_signal(base.t, *effects["drift"])
    if "transient" in effects:
        add = add + transient_signal(base.t, base.events, *effects["transient"])
    y = y + add[:, None]
    return y - y[base.rest].mean(axis=0)


def play_slips(x, width):
    """(p, k): the play p = play(x, width) (T, C) and k (T, C) int, the sample whose input p
    follows: p_t = x_(k_t) + c_t with c_t in {-w, 0, +w} (0 only before the first clamp,
    k = 0). With k held, p is affine in x: the play's derivative."""
    p = play(x.copy(), width)
    T = len(x)
    idx = np.arange(T)[:, None]
    tied = (p == x - width) | (p == x + width)
    tied[0] = True
    k = np.maximum.accumulate(np.where(tied, idx, 0), axis=0)
    return p, k


# --- leak: levels of a sealed, leaking active module ---------------------------------

def leaked_levels(t, s_nom, commands, module, lam, inflation_step, deflation_step):
    """Level (T,) of ``module`` when it is sealed after reaching each commanded target and
    then loses ds/dt = -lam s until the next command. s_nom : (T,) its simulated level;
    commands : (time_s, module, target) sorted; *_step : level change per sample."""
    cmds = [(tc, tg) for tc, m, tg in commands if m in (module, -1)]
    dt = t[1] - t[0]
    s = np.empty_like(s_nom)
    s[0] = s_nom[0]
    target, sealed = s_nom[0], True
    ci = 0
    for k in range(1, len(t)):
        while ci < len(cmds) and cmds[ci][0] <= t[k - 1] + 1e-9:
            target, sealed = cmds[ci][1], False
            ci += 1
        cur = s[k - 1]
        if sealed:
            if ci > 0:        # sealed after a command: leaking
                cur = cur * np.exp(-lam * dt)
        else:
            cur = cur + np.clip(target - cur, -deflation_step, inflation_step)
            if abs(cur - target) < 1e-12:
                sealed = True
        s[k] = cur
    return s


def level_lookup(s, out):
    """f(s) for the channels' outputs out (T, C) against the level s (T,): the samples of
    the longest strictly monotone run of s (a ramp), plus its end points; returns
    (s_sorted (G,), out_sorted (G, C))."""
    ds = np.sign(np.diff(s))
    if len(ds) == 0:
        return None
    # maximal runs of one sign of ds; the first longest run of nonzero sign
    cut = np.flatnonzero(ds[1:] != ds[:-1]) + 1
    starts, ends = np.r_[0, cut], np.r_[cut, len(ds)]
    length = np.where(ds[starts] != 0, ends - starts, 0)
    j = int(np.argmax(length))
    if length[j] == 0:
        return None
    idx = np.arange(starts[j], ends[j] + 1)
    order = np.argsort(s[idx])
    return s[idx][order], out[idx][order]


def leak_levels_table(t, s_nom, commands, module, inflation_step, deflation_step):
    """(J, T) leaked levels of ``module`` for lambda on LEAK_GRID (``leaked_levels``)."""
    return np.array([s_nom if lam == 0 else
                     leaked_levels(t, s_nom, commands, module, lam, inflation_step,
                                   deflation_step) for lam in LEAK_GRID])


def leak_table_for(s_nom, levels, out):
    """(J, T, C) leak_c = f_c(levels[j]) - f_c(s_nom), f_c read off the ramp of ``out``
    (T, C) against s_nom (``level_lookup``); zeros without a ramp."""
    J, T = levels.shape
    C = out.shape[1]
    lk = level_lookup(s_nom, out)
    if lk is None:
        return np.zeros((J, T, C))
    sg, og = lk
    tab = np.empty((J, T, C))
    for c in range(C):
        f_nom = np.interp(s_nom, sg, og[:, c])
        tab[:, :, c] = np.interp(levels.ravel(), sg, og[:, c]).reshape(J, T) - f_nom
    return tab


def leak_table(t, s_nom, out, commands, module, inflation_step, deflation_step):
    """(J, T, C): leak_c(t) = f_c(s_leak) - f_c(s_nom) for lambda on LEAK_GRID."""
    lk = level_lookup(s_nom, out)
    T, C = out.shape
    tab = np.zeros((len(LEAK_GRID), T, C))
    if lk is None:
        return tab
    sg, og = lk

    def f(s):
        return np.column_stack([np.interp(s, sg, og[:, c]) for c in range(C)])

    f_nom = f(s_nom)
    for j, lam in enumerate(LEAK_GRID):
        if lam == 0:
            continue
        tab[j] = f(leaked_levels(t, s_nom, commands, module, lam, inflation_step,
                                 deflation_step)) - f_nom
    return tab
