"""``foamsim diagnose``: where the sim-to-real gap lies, which catalogued effect explains it,
and how far it shrinks on withheld trials.

Steps (docs/diagnosis.md states every definition):
1. simulate the protocol once; normalise the logs (``logs.normalise``); the paper's scale
   (one global % of R0 per simulator unit) is fitted by least squares over all trials and
   channels on t <= the first event's window end (Fig. 4b: the data before the first event
   and the first event's response);
2. localisation: residual RMS (real - scaled simulation) per channel and window, and the
   paper's event metric for real and scaled simulated data;
3. attribution by leave-one-trial-out forward selection over the catalogue
   (``effects.py``); every model refits its own global scale (a nuisance parameter) on the
   training trials; the acceptance rules are the constants below, fixed before any test
   or benchmark was run;
4. Shapley shares of the held-out error reduction among the accepted effects.

Acceptance rules (all must hold for the candidate added to the current set S):
- ``improves every fold``: held-out MSE(S + e) < MSE(S) in every fold;
- ``closes the gap``: mean reduction >= MIN_GAP_FRACTION x the noise-corrected gap of S,
  gap(S) = mean held-out MSE(S) - noise_floor**2, and gap(S) > 0;
- ``above the noise``: mean reduction >= MIN_NOISE_FRACTION x noise_floor**2 and
  >= MIN_REDUCTION_ABS;
- ``transfers``: the effect's signed amplitude (drift rate) has one sign in every fold;
- ``significant``: the fold-pooled reduction is significant against a seeded block
  bootstrap of the trials' noise (``null_noise``, ``significance``), z >= the normal
  quantile of BOOT_FAMILY_ALPHA / (candidates tested in the step).
The candidate passing them with the largest mean reduction is added; selection stops when
none passes. Nothing accepted -> ``selected_effects = []`` (reported as ``none``).

noise_floor: the trial-to-trial RMS, sqrt(sum (y_k - mean_k y)**2 / ((n - 1) N)) over the
trials resampled on the simulation grid (t >= 5 s): the error no deterministic model of the
protocol can beat on a withheld trial.
"""
from __future__ import annotations

import itertools
import math
import time
import warnings
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import least_squares

from spring_model.errors import InputError
from spring_model.events import event_excess
from spring_model.records import to_json

from . import effects as fx
from . import refit as rf
from .logs import R0_SECONDS, SensorLogs, normalise

# --- acceptance rules: fixed in code before any test or benchmark result was seen ---------
RULES = ("improves_every_fold", "closes_gap", "above_noise", "transfers", "significant")
MIN_GAP_FRACTION = 0.25      # closes >= 25 % of the current noise-corrected gap
MIN_NOISE_FRACTION = 0.05    # reduction >= 5 % of the noise variance
MIN_REDUCTION_ABS = 1e-4     # [(% of R0)^2] and >= (0.01 % of R0)^2
MAX_SHAPLEY_EFFECTS = 4      # Shapley over more accepted effects is not computed
MIN_PRIOR_NOISE = 0.05       # [% of R0] noise used for the gain prior when the floor is ~0
SCORE_FROM_S = R0_SECONDS    # held-out errors over samples with t >= 5 s
# significance against coloured noise (added for issue 6 after 3 of 60 false positives under
# AR(1) noise; fixed before the validation benchmark, see docs/diagnosis.md):
BOOT_REPLICATES = 499        # block-bootstrap replicates of each held-out trial's noise
FOLD_VARIANCE_FACTOR = 2.0   # fold-pooled null variance of the noise cross term (derived)
BOOT_FAMILY_ALPHA = 0.01     # per selection step, Bonferroni over the candidates tested
BLOCK_CORR_TIMES = 10.0      # block length = 10 x the noise's 1/e correlation time ...
MIN_BLOCK_SAMPLES = 10       # ... but >= 10 samples
MAX_BLOCK_FRACTION = 0.25    # ... and <= 1/4 of the trial's duration
BOOT_SEED = 20240606         # the bootstrap's RNG seed (the diagnosis is deterministic)

VALIDATION7_WINDOWS = (("baseline", 5.0, 34.0), ("inflating", 34.0, 40.0),
                       ("hold", 40.0, 48.0), ("deflating", 48.0, 54.0))
RAMP_WINDOW_S = 6.0


def windows_for(protocol) -> list:
    """[(name, t0, t1)], t1 = inf for ``late``. For validation7 the issue's fixed windows;
    otherwise baseline [5, first command), then per command 'inflating'/'deflating' for
    6 s and 'hold' to the next command (numbered when repeated), and 'late'."""
    times = sorted({float(c[0]) for c in protocol.commands})
    if protocol.name == "validation7" and times == [34.0, 48.0]:
        return [*VALIDATION7_WINDOWS, ("late", 54.0, math.inf)]
    out = [("baseline", R0_SECONDS, times[0] if times else math.inf)]
    seen = {}
    for i, tc in enumerate(times):
        nxt = times[i + 1] if i + 1 < len(times) else math.inf
        up = any(c[2] >= 0.5 for c in protocol.commands if float(c[0]) == tc)
        nm = "inflating" if up else "deflating"
        seen[nm] = seen.get(nm, 0) + 1
        sfx = "" if seen[nm] == 1 else str(seen[nm])
        out.append((nm + sfx, tc, min(tc + RAMP_WINDOW_S, nxt)))
        if i + 1 < len(times) and tc + RAMP_WINDOW_S < nxt:
            out.append(("hold" + sfx, tc + RAMP_WINDOW_S, nxt))
    last = times[-1] + RAMP_WINDOW_S if times else R0_SECONDS
    out.append(("late", last, math.inf))
    return out


@dataclass(frozen=True)
class Data:
    """The normalised logs on the simulation's terms. For trial k: y[k] (N_k,) [% of R0]
    of all channels concatenated; fi[k] (N_k,) flat index into a (T, C) model, w[k] (N_k,)
    interpolation weight toward the next sample; score[k] (N_k,) bool, t >= 5 s."""
    trials: tuple
    channels: tuple
    y: tuple
    fi: tuple
    w: tuple
    score: tuple
    t: tuple
    ch: tuple
    n_outside: int


def build_data(logs: SensorLogs, t_sim) -> Data:
    C = len(logs.channels)
    T = len(t_sim)
    ys, fis, ws, scs, ts, chs = [], [], [], [], [], []
    n_out = 0
    for tr in logs.trials:
        y, fi, w, sc, tt, cc = [], [], [], [], [], []
        for c, (m, s) in enumerate(logs.channels):
            ch = logs.channel(tr, m, s)
            inside = (ch.time >= t_sim[0] - 1e-9) & (ch.time <= t_sim[-1] + 1e-9)
            n_out += int((~inside).sum())
            tk = ch.time[inside]
            j = np.clip(np.searchsorted(t_sim, tk, side="right") - 1, 0, T - 2)
            wk = np.clip((tk - t_sim[j]) / (t_sim[j + 1] - t_sim[j]), 0.0, 1.0)
            y.append(ch.value[inside])
            fi.append(j * C + c)
            w.append(wk)
            sc.append(tk >= SCORE_FROM_S - 1e-9)
            tt.append(tk)
            cc.append(np.full(len(tk), c))
        ys.append(np.concatenate(y))
        fis.append(np.concatenate(fi))
        ws.append(np.concatenate(w))
        scs.append(np.concatenate(sc))
        ts.append(np.concatenate(tt))
        chs.append(np.concatenate(cc))
    return Data(tuple(logs.trials), tuple(logs.channels), tuple(ys), tuple(fis), tuple(ws),
                tuple(scs), tuple(ts), tuple(chs), n_out)


def at_data(model, data: Data, k: int):
    """The model (T, C) at trial k's samples (N_k,)."""
    flat = model.reshape(-1)
    C = model.shape[1]
    fi, w = data.fi[k], data.w[k]
    nxt = np.minimum(fi + C, flat.size - 1)
    return (1 - w) * flat[fi] + w * flat[nxt]


def noise_floor(data: Data, t_sim) -> float:
    """Trial-to-trial RMS [% of R0] on the simulation grid (t >= 5 s)."""
    n = len(data.trials)
    C = len(data.channels)
    grid = t_sim[t_sim >= SCORE_FROM_S - 1e-9]
    Y = np.empty((n, len(grid), C))
    for k in range(n):
        for c in range(C):
            m = data.ch[k] == c
            Y[k, :, c] = np.interp(grid, data.t[k][m], data.y[k][m])
    dev = Y - Y.mean(axis=0)
    return float(np.sqrt((dev ** 2).sum() / ((n - 1) * dev[0].size)))


# --- significance against coloured noise ----------------------------------------------

@dataclass(frozen=True)
class NullNoise:
    """Block-bootstrap replicates of each trial's noise, for the ``significant`` rule.

    The noise of trial k is estimated without any model, as its deviation from the mean of
    the other trials at its own sample times, e_k = sqrt((n - 1) / n) (y_k - mean_{j != k}
    y_j) (the factor restores the variance of one trial's noise; a deterministic effect
    common to the trials cancels, so the estimate is the same under every hypothesis).
    corr_time_s: the lag at which the autocorrelation of the e_k, pooled over trials and
    channels, first falls below 1/e. Blocks of block_s = BLOCK_CORR_TIMES x corr_time_s
    (clipped to [MIN_BLOCK_SAMPLES samples, MAX_BLOCK_FRACTION x duration]) tile each
    trial's time axis; every replicate copies into each block a stretch of e_k starting at
    a uniformly random time, the same stretch for every channel (cross-channel correlation
    kept), then subtracts each channel's mean over t <= 5 s, as the hardware normalisation
    does, so the replicate also carries the R0 offset a coloured noise leaves in a trial.
    star[k] : (BOOT_REPLICATES, n_scored_k) float32, the replicates at the scored samples."""
    star: tuple
    corr_time_s: float
    block_s: float


def null_noise(data: Data) -> NullNoise:
    n = len(data.trials)
    C = len(data.channels)
    f = math.sqrt((n - 1) / n)
    e = []
    for k in range(n):
        ek = np.empty_like(data.y[k])
        for c in range(C):
            m = data.ch[k] == c
            others = [np.interp(data.t[k][m], data.t[j][data.ch[j] == c],
                                data.y[j][data.ch[j] == c]) for j in range(n) if j != k]
            ek[m] = f * (data.y[k][m] - np.mean(others, axis=0))
        e.append(ek)
    # pooled autocorrelation in sample lags; the lag converted with the median sample step
    dts, series = [], []
    for k in range(n):
        for c in range(C):
            m = data.ch[k] == c
            if m.sum() >= 4:
                dts.append(float(np.median(np.diff(data.t[k][m]))))
                series.append(e[k][m] - e[k][m].mean())
    dt = float(np.median(dts)) if dts else 1.0
    max_lag = max(1, min(len(x) for x in series) // 4) if series else 1
    num = np.zeros(max_lag + 1)
    den = np.zeros(max_lag + 1)
    for x in series:
        for lag in range(max_lag + 1):
            num[lag] += float(x[:len(x) - lag] @ x[lag:])
            den[lag] += (len(x) - lag)
    acf = num / np.maximum(den, 1)
    if acf[0] <= 0:
        lag_e = 0.0
    else:
        acf = acf / acf[0]
        below = np.nonzero(acf < math.exp(-1))[0]
        lag_e = float(below[0]) if len(below) else float(max_lag)
    corr = lag_e * dt
    dur = min(float(data.t[k].max() - data.t[k].min()) for k in range(n))
    block = min(max(BLOCK_CORR_TIMES * corr, MIN_BLOCK_SAMPLES * dt), MAX_BLOCK_FRACTION * dur)
    B = BOOT_REPLICATES
    src_t = [[data.t[j][data.ch[j] == c] for c in range(C)] for j in range(n)]
    src_e = [[e[j][data.ch[j] == c] for c in range(C)] for j in range(n)]
    span = [(float(data.t[j].min()), float(data.t[j].max())) for j in range(n)]
    star = []
    for k in range(n):
        rng = np.random.default_rng([BOOT_SEED, k])
        t_lo, t_hi = span[k]
        nb = int(math.ceil((t_hi - t_lo) / block)) + 1
        # each block: a source trial (any trial: the noise is taken as the same process in
        # every trial) and a source start time inside it
        which = rng.integers(0, n, size=(B, nb))
        u = rng.uniform(0.0, 1.0, size=(B, nb))
        lo = np.array([a for a, _ in span])[which]
        hi = np.array([max(a, b - block) for a, b in span])[which]
        shift = lo + u * (hi - lo) - (t_lo + block * np.arange(nb))[None, :]
        out = []
        for c in range(C):
            tc = src_t[k][c]
            jb = np.minimum(((tc - t_lo) / block).astype(int), nb - 1)
            src = tc[None, :] + shift[:, jb]
            wh = which[:, jb]
            z = np.empty(src.shape)
            for jj in range(n):
                m = wh == jj
                tj = src_t[jj][c]
                idx = np.clip(np.rint(np.interp(src[m], tj, np.arange(len(tj)))).astype(int),
                              0, len(tj) - 1)
                z[m] = src_e[jj][c][idx]
            rest = tc <= R0_SECONDS + 1e-9
            if rest.any():
                z -= z[:, rest].mean(axis=1, keepdims=True)
            out.append(z[:, data.score[k][data.ch[k] == c]].astype(np.float32))
        star.append(np.concatenate(out, axis=1))
    return NullNoise(tuple(star), corr, block)


def significance(model: "Model", null: NullNoise, fits_before, fits_after,
                 folds) -> tuple:
    """(z, p): one-sided test that the mean held-out MSE reduction from the fold fits
    fits_before (S) to fits_after (S + e), pooled (averaged) over the folds, exceeds what
    noise gives. With r_S, r_Se the held-out residuals (data - model) and
    delta = r_S - r_Se (the change of the model, fixed by the training trials), the
    reduction is mean(r_S**2 - r_Se**2) = mean(2 r_S delta - delta**2); if S were right,
    r_S would be the held-out trial's noise n. Null replicates: n replaced by the trial's
    bootstrap replicates (independent between folds), the term 2 n delta scaled by
    sqrt(FOLD_VARIANCE_FACTOR): the held-out noise of trial k also entered the other folds'
    training fits, so for a linear fit the fold-pooled cross terms n_k . P n_j each occur
    twice and their variance is twice what independent folds would give. z: the observed
    pooled reduction minus the replicates' mean, over their sd; p = 1 - Phi(z) (the
    statistic is a weighted sum over thousands of samples)."""
    obs = 0.0
    lin = np.zeros(BOOT_REPLICATES)
    quad = 0.0
    for (_, k), fb, fa in zip(folds, fits_before, fits_after):
        rb, ra = -model.heldout_residual(fb, k), -model.heldout_residual(fa, k)   # y - m
        d = rb - ra
        obs += float(np.mean(rb ** 2 - ra ** 2))
        lin += 2.0 * (null.star[k] @ d.astype(np.float32)).astype(float) / len(d)
        quad += float(d @ d) / len(d)
    f = len(folds)
    star = (math.sqrt(FOLD_VARIANCE_FACTOR) * lin - quad) / f
    sd = float(np.std(star))
    obs /= f
    if sd <= 0:
        z = math.inf if obs > float(np.mean(star)) + 1e-12 * max(1.0, abs(obs)) else -math.inf
    else:
        z = (obs - float(np.mean(star))) / sd
    return z, float(0.5 * math.erfc(z / math.sqrt(2.0)))


# --- the simulation ------------------------------------------------------------------

def simulate_base(protocol, params, channels) -> tuple:
    """Run the protocol once; returns (SimBase, raw outputs (T, C), active module)."""
    from spring_model.actuation import simulate
    from spring_model.network import network_for
    from spring_model.protocol import check_protocol
    layout = check_protocol(protocol)
    for m, s in channels:
        if m >= layout.n_modules:
            raise InputError(f"data: module {m}: expected 0..{layout.n_modules - 1} for "
                             f"protocol {protocol.name}")
    s0 = protocol.levels(layout, params)
    net = network_for(layout, params, s0, sleeve=protocol.sleeve)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        log = simulate(net, params, s0, protocol.schedule(layout.n_modules),
                       protocol.duration_s)
    t = log.time
    out = np.column_stack([log.output[:, m, s] for m, s in channels])
    rest = t <= R0_SECONDS + 1e-9
    d = out - out[rest].mean(axis=0)
    events = tuple(sorted({float(c[0]) for c in protocol.commands}))
    active = int(protocol.commands[0][1]) if protocol.commands else -1
    dt = params.actuation.dt
    span = params.module.r_max - params.module.r_min
    if active >= 0:
        tab = fx.leak_table(t, log.levels[:, active], out, protocol.commands, active,
                            params.module.inflation_rate / span * dt,
                            params.module.deflation_rate / span * dt)
    else:
        tab = np.zeros((len(fx.LEAK_GRID),) + out.shape)
    lv_tab = (fx.leak_levels_table(t, log.levels[:, active], protocol.commands, active,
                                   params.module.inflation_rate / span * dt,
                                   params.module.deflation_rate / span * dt)
              if active >= 0 else None)
    base = fx.SimBase(t=t, d=d, channels=tuple(channels), events=events, leak_table=tab,
                      dt=dt, level=log.levels[:, active] if active >= 0 else None,
                      leak_levels=lv_tab)
    return base, out, active


# --- fitting ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Fit:
    effects: tuple     # effect, refitted-parameter and STRUCTURE names
    scale: float
    params: dict       # name -> np.ndarray (a refitted parameter: [theta = log factor])
    cost: float
    x: np.ndarray
    mode: str | None = None   # the compression reading (None: the parameter file's)
    struct: np.ndarray | None = None   # (C, STRUCT_DEGREE + 1) STRUCTURE coefficients:
                                       # b_cp [% of R0], then w [% of R0 / sim unit] (the
                                       # same in every row)


# --- the quasi-static structural term (issue 15): fixed in code before the validation run --
STRUCTURE = "structure"
STRUCT_DEGREE = 2     # q_c(t) = sum_p b_cp u(t)**p, u = active level - its level at rest:
                      # a per-channel quadratic in the level state [% of R0]; u is the leaked
                      # level when the set has a leak, and q goes through the relaxation
                      # (a linear filter) when the set has one: the term is a correction of
                      # the output as a function of the level, before the sensor path. The
                      # term is orthogonal to the global scale's direction (d of all channels
                      # stacked) over the training samples: q = sum_p b_cp phi_p - w d, so
                      # the scale stays what the rest of the model gives

ORDER = rf.REFIT_PARAMS + (STRUCTURE,) + fx.NAMES      # names in a fitted set, in this order


def level_basis(base: fx.SimBase, level=None, relaxation=None) -> np.ndarray | None:
    """(T, STRUCT_DEGREE) u**p on the simulation grid, u the active module's level (``level``,
    default the simulated one) minus the simulated level's mean over t <= 5 s, through the
    relaxation (g, tau) when given; None without an active module."""
    if base.level is None:
        return None
    lv = base.level if level is None else level
    u = lv - base.level[base.rest].mean()
    phi = np.column_stack([u ** p for p in range(1, STRUCT_DEGREE + 1)])
    if relaxation is not None:
        phi = fx.prony(phi, base.dt, [tuple(relaxation)])
    return phi - phi[base.rest].mean(axis=0)


def _param_entries(sens) -> dict:
    """Catalogue entries of the refittable parameters: theta = log factor, signed (its sign
    must agree across folds), bounds rf.FACTOR_BOUNDS; compression has no continuous
    parameter (a discrete choice among the other readings, made by each fit)."""
    if sens is None:
        return {}
    lo, hi = (math.log(b) for b in rf.FACTOR_BOUNDS)
    out = {n: fx.Effect(n, ("log_factor",), (lo,), (hi,), ((0.0,),), signed=0)
           for n in sens.refittable if n != "compression"}
    if "compression" in sens.refittable:
        out["compression"] = fx.Effect("compression", (), (), (), ((),))
    return out


def _at_grid(a, data: Data, k: int):
    """a (T, P) channel-independent, at trial k's samples (N_k, P)."""
    C = len(data.channels)
    j = data.fi[k] // C
    w = data.w[k][:, None]
    return (1 - w) * a[j] + w * a[np.minimum(j + 1, len(a) - 1)]


class Model:
    """Fits effect sets on trial subsets, cached by (effect set, training trials)."""

    def __init__(self, base: fx.SimBase, data: Data, sigma: float, scale0: float,
                 sens: rf.Sensitivity | None = None):
        self.base, self.data = base, data
        self.sens = sens
        self.cat = {**fx.catalogue(data.channels), **_param_entries(sens)}
        self.prior_sigma = max(sigma, MIN_PRIOR_NOISE)
        self.scale0 = scale0
        self.cache = {}
        self.phi = level_basis(base)
        if self.phi is not None:        # no nonlinear parameter: solved in closed form
            self.cat[STRUCTURE] = fx.Effect(STRUCTURE, (), (), (), ((),))
            self.phi_k = [_at_grid(self.phi, data, k) for k in range(len(data.trials))]
            self._nominal = {}     # train trials -> (channel, nominal basis, its Gram)

    def base_for(self, effects, x, mode=None, raw=None) -> fx.SimBase:
        """The SimBase with d from the refitted parameters in ``effects`` (theta in x) and
        reading ``mode``; ``raw`` (T, C) replaces the expansion (a re-simulation)."""
        _, p = self._unpack(effects, x)
        th = {n: float(p[n][0]) for n in effects if n in rf.REFIT_PARAMS and n != "compression"}
        if raw is None:
            if self.sens is None or (not th and mode in (None, self.sens.mode0)):
                return self.base
            raw = self.sens.raw(th, mode)
        d = raw - raw[self.base.rest].mean(axis=0)
        if "leak" in effects and self.base.leak_levels is not None:
            # the leak read off the refitted base's own ramp (LEAK_ON_REFIT)
            return replace(self.base, d=d, leak_out=raw)
        return replace(self.base, d=d)

    def _unpack(self, effects, x):
        out, i = {}, 1
        for e in effects:
            n = len(self.cat[e].names)
            out[e] = x[i:i + n]
            i += n
        return x[0], out

    def predict(self, effects, x, mode=None, raw=None, struct=None, base=None):
        """Model (T, C) [% of R0]; ``struct``: the STRUCTURE coefficients (Fit.struct),
        required when STRUCTURE is in ``effects``; ``base``: ``base_for``'s result when at
        hand."""
        scale, p = self._unpack(effects, x)
        base = self.base_for(effects, x, mode, raw) if base is None else base
        y = fx.predict(base, scale, {e: v for e, v in p.items() if e in fx.NAMES}, self.cat)
        if STRUCTURE in effects:
            y = y + self.structure_term(struct, effects, x, d=base.d)
        return y

    def predict_fit(self, fit: Fit, raw=None):
        return self.predict(fit.effects, fit.x, fit.mode, raw, fit.struct)

    def struct_basis(self, effects, x):
        """(T, P) the STRUCTURE basis for the set ``effects`` at x: the level basis at the
        leaked level (leak in the set) and through the relaxation (relaxation in the set)."""
        if "leak" not in effects and "relaxation" not in effects:
            return self.phi
        _, p = self._unpack(effects, x)
        lv = fx.leak_level(self.base, p["leak"][0]) if "leak" in effects else None
        return level_basis(self.base, lv, p["relaxation"] if "relaxation" in effects else None)

    def structure_term(self, struct, effects, x, mode=None, raw=None, nominal=False, d=None):
        """(T, C) q_c(t) = sum_p b_cp phi_p(t) - w d_c(t) for coefficients ``struct``
        (C, P + 1) (Fit.struct), d of the set's base (``base_for``, or ``d``); ``nominal``:
        phi at the simulated level, without the leak and the relaxation (the quasi-static
        part)."""
        d = self.base_for(effects, x, mode, raw).d if d is None else d
        phi = self.phi if nominal else self.struct_basis(effects, x)
        return phi @ struct[:, :-1].T - struct[0, -1] * d

    def _gram(self, F, ch) -> np.ndarray:
        """(C P, C P) the block-diagonal Gram matrix of the level basis F (N, P) at samples
        of channels ch (N,): block c = sum over channel c's samples of F F^T."""
        C, P = len(self.data.channels), STRUCT_DEGREE
        G = np.zeros((C * P, C * P))
        for p in range(P):
            for q in range(p, P):
                v = np.bincount(ch, weights=F[:, p] * F[:, q], minlength=C)
                G[np.arange(C) * P + p, np.arange(C) * P + q] = v
                G[np.arange(C) * P + q, np.arange(C) * P + p] = v
        return G

    def _project(self, effects, x, train, res, d):
        """Variable projection of STRUCTURE: the least-squares coefficients of the level
        basis (one block of columns per channel, B), made orthogonal to the stacked d (the
        set's simulated trace, D) over the training samples, in closed form. With
        Bo = B - D w^T, w = B^T D / D.D, the normal equations are
        (B^T B - g g^T / D.D) b = -(B^T r - g D.r / D.D), g = B^T D: B^T B is block-diagonal
        and every product is a per-channel sum, so B is never formed. Returns the projected
        residuals r + Bo b and Fit.struct."""
        C, P = len(self.data.channels), STRUCT_DEGREE
        key = tuple(train)
        if key not in self._nominal:          # per training set: samples' channels, nominal
            ch = np.concatenate([self.data.ch[k] for k in train])   # basis and its Gram
            F0 = np.concatenate([self.phi_k[k] for k in train])
            self._nominal[key] = (ch, F0, self._gram(F0, ch))
        ch, F, G = self._nominal[key]
        phi = self.struct_basis(effects, x)
        if phi is not self.phi:        # the leaked or relaxed basis of this evaluation
            F = np.concatenate([_at_grid(phi, self.data, k) for k in train])
            G = self._gram(F, ch)
        D = np.concatenate([at_data(d, self.data, k) for k in train])
        r = np.concatenate(res)

        def per_channel(v):            # (N,) -> (C P,): sum_(i in c) F_ip v_i
            return np.column_stack([np.bincount(ch, weights=F[:, p] * v, minlength=C)
                                    for p in range(P)]).reshape(-1)
        g, Br, DD = per_channel(D), per_channel(r), float(D @ D)
        wv = g / DD if DD > 0 else np.zeros(C * P)
        M = G - np.outer(g, wv)
        b = -np.linalg.lstsq(M, Br - wv * float(D @ r), rcond=None)[0]
        bm = b.reshape(C, P)
        r = r + np.einsum("np,np->n", F, bm[ch]) - D * float(wv @ b)
        coef = np.column_stack([bm, np.full(C, float(wv @ b))])
        cuts = np.cumsum([len(x_) for x_ in res])[:-1]
        return list(np.split(r, cuts)), coef

    def _residual(self, effects, train, mode=None):
        plain = tuple(e for e in effects if e != STRUCTURE)   # STRUCTURE has no x entry

        def r(x, coef=False):
            base = self.base_for(effects, x, mode)
            m = self.predict(plain, x, mode, base=base)
            res = [at_data(m, self.data, k) - self.data.y[k] for k in train]
            cf = None
            if STRUCTURE in effects:
                res, cf = self._project(effects, x, train, res, base.d)
            if coef:
                return cf
            if "gain" in effects:
                _, p = self._unpack(effects, x)
                res.append(self.prior_sigma * (p["gain"] - 1.0) / fx.GAIN_PRIOR_SD)
            return np.concatenate(res)
        return r

    def fit(self, effects, train, parent: Fit | None = None) -> Fit:
        effects = tuple(sorted(effects, key=ORDER.index))
        key = (effects, tuple(train))
        if key in self.cache:
            return self.cache[key]
        lo = [-np.inf] + [v for e in effects for v in self.cat[e].lower]
        hi = [np.inf] + [v for e in effects for v in self.cat[e].upper]
        starts = []
        new = [e for e in effects if parent is None or e not in parent.effects]
        base_x = {e: (parent.params[e] if parent is not None and e in parent.params else None)
                  for e in effects}
        s_start = parent.scale if parent is not None else self.scale0
        combos = itertools.product(*[self.cat[e].starts if e in new else (None,)
                                     for e in effects])
        for combo in combos:
            x = [s_start]
            for e, st in zip(effects, combo):
                x += list(st) if st is not None else list(base_x[e])
            starts.append(np.clip(np.array(x, float), lo, hi))
        if "compression" in effects and parent is not None and "compression" in parent.effects:
            modes = [parent.mode]         # the reading chosen when compression was added
        elif "compression" in effects:    # the discrete choice: every other reading
            modes = [m for m in rf.COMPRESSIONS if m != self.sens.mode0]
        else:
            modes = [None]
        best, best_mode, best_fun = None, None, None
        for mode in modes:
            fun = self._residual(effects, train, mode)
            for x0 in starts:
                x0 = _best_scale_start(fun, x0)
                res = least_squares(fun, x0, bounds=(lo, hi), x_scale="jac", max_nfev=200,
                                    diff_step=1e-4)
                if best is None or res.cost < best.cost:
                    best, best_mode, best_fun = res, mode, fun
        scale, p = self._unpack(effects, best.x)
        f = Fit(effects, float(scale), {e: np.array(v) for e, v in p.items()},
                float(best.cost), best.x, best_mode,
                best_fun(best.x, coef=True) if STRUCTURE in effects else None)
        self.cache[key] = f
        return f

    def heldout_residual(self, fit: Fit, k: int):
        """Model minus data at trial k's scored samples (t >= 5 s)."""
        m = self.predict_fit(fit)
        return (at_data(m, self.data, k) - self.data.y[k])[self.data.score[k]]

    def heldout_mse(self, fit: Fit, k: int) -> float:
        return float(np.mean(self.heldout_residual(fit, k) ** 2))


def _best_scale_start(fun, x0):
    """x0 with its scale (x0[0]) replaced by the least-squares scale given the rest: the
    residuals are affine in the scale, r = scale u + v. (Issue 15: from the parent's scale a
    fit could stop at a poor scale, e.g. at 0 when the bare simulator's best scale is
    negative under a wrong compression reading.)"""
    x1 = x0.copy()
    x1[0] = 0.0
    v = fun(x1)
    x1[0] = 1.0
    u = fun(x1) - v
    uu = float(u @ u)
    if uu > 0 and np.isfinite(uu):
        x1[0] = -float(u @ v) / uu
        return x1
    return x0


def _folds(trials):
    idx = range(len(trials))
    return [(tuple(j for j in idx if j != k), k) for k in idx]


def _cv(model: Model, effects, folds, parents=None):
    """Fold fits and held-out MSEs for an effect set."""
    fits, mses = [], []
    for i, (train, test) in enumerate(folds):
        f = model.fit(effects, train, parents[i] if parents else None)
        fits.append(f)
        mses.append(model.heldout_mse(f, test))
    return fits, np.array(mses)


def shapley(values: dict, players) -> dict:
    """Shapley values of v(S) (dict frozenset -> value) over players."""
    n = len(players)
    out = {}
    for p in players:
        others = [q for q in players if q != p]
        tot = 0.0
        for r in range(n):
            for S in itertools.combinations(others, r):
                w = math.factorial(r) * math.factorial(n - r - 1) / math.factorial(n)
                tot += w * (values[frozenset(S) | {p}] - values[frozenset(S)])
        out[p] = tot
    return out


def paper_scale(base: fx.SimBase, data: Data, t_end: float) -> float:
    """Least-squares global scale on t <= t_end over all trials and channels."""
    num = den = 0.0
    for k in range(len(data.trials)):
        m = data.t[k] <= t_end + 1e-9
        s = at_data(base.d, data, k)[m]
        num += float(s @ data.y[k][m])
        den += float(s @ s)
    if den == 0:
        raise InputError("the simulation does not respond before the first event's window "
                         "end; expected a protocol whose first event moves the sensors")
    return num / den


def localisation(base, data: Data, scale, windows, protocol) -> dict:
    model = scale * base.d
    rms = {}
    for c, (m, s) in enumerate(data.channels):
        row = {}
        for name, t0, t1 in windows:
            r = []
            for k in range(len(data.trials)):
                sel = (data.ch[k] == c) & (data.t[k] >= t0 - 1e-9) & (data.t[k] < t1 - 1e-9
                                                                       if math.isfinite(t1)
                                                                       else True)
                r.append((at_data(model, data, k) - data.y[k])[sel])
            r = np.concatenate(r)
            row[name] = float(np.sqrt(np.mean(r ** 2))) if len(r) else None
        rms[f"{m}_{s}"] = row
    events = {}
    for ev in protocol.events:
        per = {}
        for c, (m, s) in enumerate(data.channels):
            real = []
            for k in range(len(data.trials)):
                sel = data.ch[k] == c
                real.append(float(event_excess(data.t[k][sel], data.y[k][sel], ev.time_s,
                                               ev.window_end_s).excess))
            sim = float(event_excess(base.t, model[:, c], ev.time_s, ev.window_end_s).excess)
            per[f"{m}_{s}"] = {"real_mean": float(np.mean(real)), "real_per_trial": real,
                               "simulated": sim, "difference": float(np.mean(real)) - sim}
        # the average of the recorded channels, per trial on the simulation grid
        avg_real = []
        for k in range(len(data.trials)):
            Yk = np.column_stack([np.interp(base.t, data.t[k][data.ch[k] == c],
                                            data.y[k][data.ch[k] == c])
                                  for c in range(len(data.channels))]).mean(axis=1)
            avg_real.append(float(event_excess(base.t, Yk, ev.time_s, ev.window_end_s).excess))
        avg_sim = float(event_excess(base.t, model.mean(axis=1), ev.time_s,
                                     ev.window_end_s).excess)
        events[ev.name] = {"t_event_s": ev.time_s, "window_end_s": ev.window_end_s,
                           "average": {"real_mean": float(np.mean(avg_real)),
                                       "real_per_trial": avg_real, "simulated": avg_sim,
                                       "difference": float(np.mean(avg_real)) - avg_sim},
                           "per_channel": per}
    return {"windows": {n: [t0, (t1 if math.isfinite(t1) else None)] for n, t0, t1 in windows},
            "unit": "% of R0", "scale_pct_per_sim_unit": scale,
            "residual_rms": rms, "event_metric": events}


@dataclass(frozen=True)
class Diagnosis:
    """A diagnosis: ``record`` is the content of diagnosis.json; beside it the arrays the
    figures need: base (the simulated protocol), data (the normalised logs), scale [% of R0
    per simulator unit] and final (T, C) the simulation with the accepted effects."""
    record: dict
    base: object
    data: Data
    scale: float
    final: np.ndarray

    def to_json(self) -> str:
        return to_json(self.record)


# --- structural remainder (issue 15): constants fixed in code before the validation run --
STRUCT_MSE_FACTOR = 3.0     # a cell (sensor class x window) is a structural remainder when its
STRUCT_MIN_PCT = 0.5        # residual MSE >= 3 noise_floor**2 and its noise-corrected RMS
                            # sqrt(MSE - noise_floor**2) >= 0.5 % of R0
PARAM_GROUP = "parameters"  # the refitted parameters as one Shapley player


def _finite(obj, path="", bad=None):
    """A copy of a record with every non-finite float replaced by None; ``bad`` collects the
    paths replaced."""
    if isinstance(obj, dict):
        return {k: _finite(v, f"{path}/{k}", bad) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v, f"{path}/{i}", bad) for i, v in enumerate(obj)]
    if isinstance(obj, np.ndarray):
        return _finite(obj.tolist(), path, bad)
    if isinstance(obj, (float, np.floating)) and not math.isfinite(float(obj)):
        if bad is not None:
            bad.append(path)
        return None
    return obj


def _num(v):
    """A float for a record, None when not finite."""
    return float(v) if v is not None and math.isfinite(float(v)) else None


def _grid_cells(t, pred_a, pred_b, cls_of, windows) -> dict:
    """{"class/window": RMS of pred_a - pred_b (T, C)} on the simulation grid, t >= 5 s."""
    sc = t >= SCORE_FROM_S - 1e-9
    T, C = pred_a[sc].shape
    cells = rf.cell_ms(np.repeat(t[sc], C), np.tile(np.arange(C), T),
                       (pred_a - pred_b)[sc].reshape(-1), cls_of, windows)
    return {f"{c}/{w}": math.sqrt(q / n) for (c, w), (q, n) in cells.items()}


def _top(cells: dict) -> dict:
    if not cells:
        return {"class": None, "window": None, "rms_pct_of_R0": None}
    k = max(cells, key=cells.get)
    return {"class": k.split("/")[0], "window": k.split("/")[1], "rms_pct_of_R0": cells[k]}


def _residual_cells(data: Data, preds, cls_of, windows) -> dict:
    """{(class, window): (sum r**2, n)} of data - model over trials k, preds[k] the model at
    trial k's scored samples (its own fit)."""
    tt, cc, rr = [], [], []
    for k, r in preds:
        sc = data.score[k]
        tt.append(data.t[k][sc])
        cc.append(data.ch[k][sc])
        rr.append(r)
    return rf.cell_ms(np.concatenate(tt), np.concatenate(cc), np.concatenate(rr), cls_of,
                      windows)


def _best_refit(model: Model, data: Data, pnames, trials, cls_of, windows):
    """The best refit (all trials) of every refittable parameter under every reading;
    returns its record and the residual cells."""
    mech = tuple(n for n in pnames if n != "compression")
    sets = [mech]
    if "compression" in pnames:
        sets.append(tuple(pnames))
    best = min((model.fit(st, trials) for st in sets), key=lambda f: f.cost)
    pred = model.predict_fit(best)
    cells = _residual_cells(data, [(k, (data.y[k] - at_data(pred, data, k))[data.score[k]])
                                   for k in trials], cls_of, windows)
    rec = {"factors": {n: math.exp(float(best.params[n][0])) for n in mech},
           "compression": best.mode or (model.sens.mode0 if model.sens else None),
           "cost": best.cost,
           "note": "every refittable parameter on the second-order expansion (bounds "
                   f"{rf.FACTOR_BOUNDS[0]}..{rf.FACTOR_BOUNDS[1]}), all trials, without the "
                   "structural term, fitted to the data minus the accepted effects' "
                   "contribution in the final fit"}
    return rec, cells


def diagnose(logs: SensorLogs, protocol, params, *, candidates=fx.NAMES,
             refit=rf.REFIT_PARAMS, structure=True, progress=None) -> Diagnosis:
    """Diagnose the gap between ``logs`` and the simulated ``protocol``.

    candidates : catalogued effects to consider (effects.NAMES or a subset).
    refit : simulator parameters the selection may refit (refit.REFIT_PARAMS or a subset;
        () for none); they compete with the effects in the same forward selection.
    structure : whether the quasi-static structural term (STRUCTURE) is a candidate too
        (needs a protocol with an active module).
    progress : optional callback ``progress(stage, done, total, note)``, once per candidate
        evaluated over the leave-one-trial-out folds (and per sensitivity simulation)."""
    t_start = time.perf_counter()
    norm = normalise(logs)
    base, _, _ = simulate_base(protocol, params, logs.channels)
    data = build_data(norm, base.t)
    sigma = noise_floor(data, base.t)
    null = null_noise(data)
    first = protocol.events[0].window_end_s if protocol.events else base.t[-1]
    scale = paper_scale(base, data, first)
    windows = windows_for(protocol)
    loc = localisation(base, data, scale, windows, protocol)
    sens, pnames = None, ()
    if refit:
        sens = rf.sensitivity(protocol, params, data.channels, progress)
        pnames = tuple(n for n in rf.REFIT_PARAMS if n in refit and n in sens.refittable)
    classes = rf.sensor_classes(protocol, params, data.channels)
    cls_of = [classes[c] for c in data.channels]
    model = Model(base, data, sigma, scale, sens)
    folds = _folds(data.trials)
    all_trials = tuple(range(len(data.trials)))
    s2 = sigma ** 2
    cur = ()
    cur_fits, cur_mse = _cv(model, cur, folds)
    base_mse = cur_mse
    steps, checks = [], {}
    use_struct = bool(structure) and model.phi is not None
    remaining = [*pnames, *([STRUCTURE] if use_struct else []), *candidates]
    def evaluate(e, given, given_fits, given_mse, alpha):
        """Fold fits of given + e and the five rules against ``given``."""
        gap = float(given_mse.mean() - s2)
        fits, mse = _cv(model, given + (e,), folds, given_fits)
        red = given_mse - mse
        eff = model.cat[e]
        if e == "compression":        # transfers: the same reading in every fold
            signs = [f.mode for f in fits]
            transfers = len(set(signs)) == 1
        else:
            signs = ([np.sign(f.params[e][eff.signed]) for f in fits]
                     if eff.signed is not None else [1.0])
            transfers = len(set(signs)) == 1 and signs[0] != 0
        rules = {
            "improves_every_fold": bool((red > 0).all()),
            "closes_gap": bool(gap > 0 and red.mean() >= MIN_GAP_FRACTION * gap),
            "above_noise": bool(red.mean() >= max(MIN_NOISE_FRACTION * s2,
                                                  MIN_REDUCTION_ABS)),
            "transfers": bool(transfers),
        }
        z, pval = significance(model, null, given_fits, fits, folds)
        rules["significant"] = bool(pval <= alpha)
        assert tuple(rules) == RULES
        check = {"given": list(given), "heldout_mse_before": given_mse.tolist(),
                 "z": _num(z), "p_value": pval, "alpha": alpha,
                 "heldout_mse_after": mse.tolist(), "gap_before": gap,
                 "gap_closed": float(red.mean() / gap) if gap > 0 else None,
                 **rules, "accepted": False}
        return (fits, mse, red, rules, pval, z), check

    while remaining:
        gap = float(cur_mse.mean() - s2)
        alpha = BOOT_FAMILY_ALPHA / len(remaining)
        trials_here = {}
        for i_e, e in enumerate(remaining):
            if progress is not None:
                progress(f"diagnose step {len(steps) + 1}", i_e, len(remaining),
                         f"{len(folds)} folds: {e}")
            trials_here[e], checks[e] = evaluate(e, cur, cur_fits, cur_mse, alpha)
        ok = [e for e in remaining if all(trials_here[e][3].values())]
        lookahead = None
        if any(e in rf.REFIT_PARAMS for e in ok):     # parameters first (PARAMETERS_FIRST)
            ok = [e for e in ok if e in rf.REFIT_PARAMS]
        elif STRUCTURE in ok and any(e in fx.NAMES for e in ok):
            # effects before the structural term when they explain it (STRUCTURE_LOOKAHEAD):
            # the term is added only if it still passes once the best passing effect is in
            e_best = max((e for e in ok if e in fx.NAMES),
                         key=lambda e: trials_here[e][2].mean())
            la, la_check = evaluate(STRUCTURE, cur + (e_best,), trials_here[e_best][0],
                                    trials_here[e_best][1], alpha)
            still = all(la[3].values())
            lookahead = {"effect": e_best, "structure_still_passes": still,
                         "mean_reduction": float(la[2].mean()), "z": _num(la[5]),
                         **la[3]}
            ok = [STRUCTURE] if still else [e_best]
        steps.append({"given": list(cur), "gap": gap,
                      "alpha": alpha,
                      "candidates": {e: {"mean_reduction": float(trials_here[e][2].mean()),
                                         "z": _num(trials_here[e][5]),
                                         "p_value": trials_here[e][4],
                                         **trials_here[e][3]} for e in remaining},
                      "structure_lookahead": lookahead,
                      "added": None})
        if not ok:
            break
        best = max(ok, key=lambda e: trials_here[e][2].mean())
        steps[-1]["added"] = best
        checks[best]["accepted"] = True
        cur = cur + (best,)
        cur_fits, cur_mse = trials_here[best][0], trials_here[best][1]
        remaining.remove(best)
    selected = list(cur)
    sel_eff = [e for e in selected if e in fx.NAMES]
    sel_par = [e for e in selected if e in rf.REFIT_PARAMS]
    sel_struct = STRUCTURE in selected

    def expand(players):
        return tuple(x for p in players for x in (sel_par if p == PARAM_GROUP else [p]))

    # Shapley shares of the mean held-out MSE reduction from the base model; the refitted
    # parameters are one player
    players = sel_eff + ([PARAM_GROUP] if sel_par else []) + ([STRUCTURE] if sel_struct else [])
    shap = {}
    if players and len(players) <= MAX_SHAPLEY_EFFECTS:
        vals = {}
        for r in range(len(players) + 1):
            for S in itertools.combinations(players, r):
                _, mse = _cv(model, expand(S), folds)
                vals[frozenset(S)] = float(base_mse.mean() - mse.mean())
        shap = shapley(vals, players)
    final = model.fit(tuple(selected), all_trials)
    final_fits, final_mse = _cv(model, tuple(selected), folds)

    def compare_rec(e):
        if e in selected:
            before_set = tuple(x for x in selected if x != e)
            after_set = tuple(selected)
        else:
            before_set, after_set = tuple(selected), tuple(selected) + (e,)
        _, mb = _cv(model, before_set, folds)
        fa, ma = _cv(model, after_set, folds)
        gap = float(mb.mean() - s2)
        red = float(mb.mean() - ma.mean())
        # a rejected candidate's all-trials fit (record only) starts from the final fit, the
        # way the selection's fold fits start from the fits they extend
        full = model.fit(after_set, all_trials, None if e in selected else final)
        return {"accepted": e in selected,
                "compared": {"before": list(before_set), "after": list(after_set)},
                "heldout_rms_before": float(np.sqrt(mb.mean())),
                "heldout_rms_after": float(np.sqrt(ma.mean())),
                "heldout_rms_before_per_fold": np.sqrt(mb).tolist(),
                "heldout_rms_after_per_fold": np.sqrt(ma).tolist(),
                "gap_closed": (red / gap) if gap > 0 else None}, fa, full

    eff_rec = {}
    for e in candidates:
        eff = model.cat[e]
        r, fa, full = compare_rec(e)
        prm = {}
        for i, nm in enumerate(eff.names):
            fv = [float(f.params[e][i]) for f in fa]
            prm[nm] = {"value": float(full.params[e][i]), "folds": fv,
                       "spread": float(np.max(fv) - np.min(fv)),
                       "bounds": [eff.lower[i], eff.upper[i]]}
        eff_rec[e] = {**r, "shapley": float(shap.get(e, 0.0)) if e in selected else 0.0,
                      "params": prm, "selection_check": checks.get(e)}
    struct_rec = None
    if use_struct:
        r, fa, full = compare_rec(STRUCTURE)
        struct_rec = {**r, "shapley": float(shap.get(STRUCTURE, 0.0)),
                      "selection_check": checks.get(STRUCTURE)}
    par_rec, comp_rec = {}, None
    for n in pnames:
        r, fa, full = compare_rec(n)
        if n == "compression":
            comp_rec = {**r, "default": sens.mode0,
                        "chosen": (final.mode if n in sel_par else sens.mode0),
                        "value_if_refitted": full.mode, "folds": [f.mode for f in fa],
                        "choices": [m for m in rf.COMPRESSIONS if m != sens.mode0],
                        "selection_check": checks.get(n)}
            continue
        fv = [math.exp(float(f.params[n][0])) for f in fa]
        v0 = float(rf.param_value(params, n))
        fac = math.exp(float(full.params[n][0]))
        par_rec[n] = {**r, "factor": fac, "factor_folds": fv,
                      "factor_spread": float(np.max(fv) - np.min(fv)),
                      "factor_bounds": list(rf.FACTOR_BOUNDS), "default": v0,
                      "value": v0 * fac, "value_folds": [v0 * f for f in fv],
                      "selection_check": checks.get(n)}
    path, acc = [{"effects": [], "parameters": [],
                  "structure": False, "heldout_rms": float(np.sqrt(base_mse.mean()))}], ()
    for e in selected:
        acc = acc + (e,)
        path.append({"effects": [x for x in acc if x in fx.NAMES],
                     "parameters": [x for x in acc if x in rf.REFIT_PARAMS],
                     "structure": STRUCTURE in acc, "added": e,
                     "heldout_rms": float(np.sqrt(_cv(model, acc, folds)[1].mean()))})

    def _name(n):
        if n == STRUCTURE:
            return "the quasi-static structural term"
        if n == "compression":
            return f"compression {final.mode}"
        if n in rf.REFIT_PARAMS:
            return f"{n} x{math.exp(float(final.params[n][0])):.3g}"
        return n
    shrink = []
    for e in selected:
        r = (eff_rec[e] if e in eff_rec else struct_rec if e == STRUCTURE else
             comp_rec if e == "compression" else par_rec[e])
        shrink.append(f"held-out residual RMS falls from {r['heldout_rms_before']:.3g} to "
                      f"{r['heldout_rms_after']:.3g} % of R0 with {_name(e)}")

    # one re-simulation at the refitted parameters verifies the expansion; the structural
    # remainder is taken on the re-simulated model
    th_final = {n: float(final.params[n][0]) for n in sel_par if n != "compression"}
    raw_sim, lin_check = None, {"resimulated": False, "rms_pct_of_R0": 0.0,
                                "max_abs_pct_of_R0": 0.0,
                                "note": "no mechanical parameter refitted: A and the "
                                        "compression reading are exact on the trajectory"}
    if any(n in rf.MECHANICAL for n in sel_par):
        pr = rf.with_params(params, {n: math.exp(v) for n, v in th_final.items()},
                            compression=final.mode)
        _, S, Cp, _ = rf.parts_trace(protocol, pr, data.channels)
        raw_sim = S + pr.sensor.A * Cp[pr.sensor.compression]
        lin = model.base_for(final.effects, final.x, final.mode).d
        rs = model.base_for(final.effects, final.x, final.mode, raw=raw_sim).d
        dif = (final.scale * (rs - lin))[base.t >= SCORE_FROM_S - 1e-9]
        lin_check = {"resimulated": True, "rms_pct_of_R0": float(np.sqrt(np.mean(dif ** 2))),
                     "max_abs_pct_of_R0": float(np.max(np.abs(dif))),
                     "note": "re-simulated traces at the refitted parameters minus the "
                             "second-order expansion, x the final scale, t >= 5 s"}
    final_pred = model.predict_fit(final, raw=raw_sim)
    # each group's "where": the final model vs the selected set without the group, refitted
    f_np = model.fit(tuple(e for e in selected if e not in sel_par), all_trials)
    f_ne = model.fit(tuple(e for e in selected if e not in sel_eff), all_trials)
    pred_no_par = model.predict_fit(f_np)
    pred_no_eff = model.predict_fit(f_ne, raw=raw_sim)
    par_where = _top(_grid_cells(base.t, final_pred, pred_no_par, cls_of, windows))
    eff_where = _top(_grid_cells(base.t, final_pred, pred_no_eff, cls_of, windows))
    # where the base differs from the parameter file's (BASE_WHERE): the final model's
    # quasi-static part (refitted parameters, reading, structural term; no effect) minus
    # the file's simulation at its best global scale, t >= 5 s
    y_base = final.scale * model.base_for(final.effects, final.x, final.mode, raw_sim).d
    if sel_struct:
        y_base = y_base + model.structure_term(final.struct, final.effects, final.x,
                                               final.mode, raw_sim, nominal=True)
    sc_t = base.t >= SCORE_FROM_S - 1e-9
    k_file = float((base.d[sc_t] * y_base[sc_t]).sum() / max((base.d[sc_t] ** 2).sum(),
                                                             1e-300))
    base_cells = _grid_cells(base.t, y_base, k_file * base.d, cls_of, windows)
    base_where = {**_top(base_cells), "changed": bool(sel_par or sel_struct),
                  "cells": base_cells, "file_scale_pct_per_unit": k_file,
                  "note": "the final model's quasi-static part (refitted parameters, reading "
                          "and structural term, no effect) minus the parameter file's "
                          "simulation at its best global scale, t >= 5 s"}
    # structural: the remainder of the final model, per sensor class and window
    fin_cells = _residual_cells(data, [(k, (data.y[k] - at_data(final_pred, data, k))
                                        [data.score[k]]) for k in all_trials], cls_of, windows)
    ho_cells = _residual_cells(data, [(k, -model.heldout_residual(f, k))
                                      for f, (_, k) in zip(final_fits, folds)], cls_of, windows)
    bare = model.fit((), all_trials)
    bare_pred = model.predict_fit(bare)
    bare_cells = _residual_cells(data, [(k, (data.y[k] - at_data(bare_pred, data, k))
                                         [data.score[k]]) for k in all_trials], cls_of, windows)

    def unexplained(q, n):
        return math.sqrt(max(q / n - s2, 0.0))
    cells = {}
    for key, (q, n) in fin_cells.items():
        hq, hn = ho_cells.get(key, (0.0, 0))
        cells[f"{key[0]}/{key[1]}"] = {
            "residual_rms": math.sqrt(q / n), "unexplained_rms": unexplained(q, n),
            "heldout_residual_rms": math.sqrt(hq / hn) if hn else None,
            "heldout_unexplained_rms": unexplained(hq, hn) if hn else None, "samples": n}
    best_refit = None
    if sel_struct:
        # where: what no refit explains (STRUCT_WHERE): the data minus the accepted effects'
        # contribution in the final fit (final model minus its quasi-static part), then the
        # best refit of every refittable parameter (every reading) to it, no STRUCTURE
        eff_part = final_pred - y_base
        clean = replace(data, y=tuple(data.y[k] - at_data(eff_part, data, k)
                                      for k in range(len(data.trials))))
        best_refit, refit_cells = _best_refit(Model(base, clean, sigma, scale, sens), clean,
                                              pnames, all_trials, cls_of, windows)
        best_refit["effects_removed"] = sel_eff
        use_cells = {f"{c}/{w}": {"residual_rms": math.sqrt(q / n),
                                  "unexplained_rms": unexplained(q, n)}
                     for (c, w), (q, n) in refit_cells.items()}
        best_refit["cells"] = {k: v["unexplained_rms"] for k, v in use_cells.items()}
    else:
        use_cells = cells
    top_key = max(use_cells, key=lambda k: use_cells[k]["unexplained_rms"]) if use_cells \
        else None
    if top_key is not None:
        top_c = use_cells[top_key]
        rule = bool(top_c["residual_rms"] ** 2 >= STRUCT_MSE_FACTOR * s2
                    and top_c["unexplained_rms"] >= STRUCT_MIN_PCT)
        present = sel_struct or rule
        tc, tw = top_key.split("/")
        text = rf.finding_text(tc, tw, top_c["unexplained_rms"])
        if sel_struct:
            text += (" (a quasi-static mismatch: the structural term was accepted; no refit "
                     "of the parameters explains it)")
        finding = (text if present else
                   f"no structural remainder above the noise (largest: {text}; noise floor "
                   f"{sigma:.2g} % of R0)")
    else:
        present, tc, tw, finding = False, None, None, "no scored samples"
        top_c = {"unexplained_rms": None}
    term, str_where = None, None
    if use_struct:
        q = (model.structure_term(final.struct, final.effects, final.x, final.mode, raw_sim)
             if sel_struct else np.zeros_like(final_pred))
        q_cells = _grid_cells(base.t, q, np.zeros_like(q), cls_of, windows)
        str_where = _top(q_cells) if sel_struct else None
        term = {**struct_rec, "accepted": sel_struct, "cells": q_cells, "where": str_where,
                "coefficients": ({f"{m}_{j}": final.struct[c].tolist()
                                  for c, (m, j) in enumerate(data.channels)}
                                 if sel_struct else None),
                "form": f"q_c(t) = sum_p b_cp u(t)**p (p = 1..{STRUCT_DEGREE}), u the active "
                        "module's simulated level minus its level at rest [% of R0]; the "
                        "coefficients in closed form (variable projection) inside every fit",
                "best_refit": best_refit}
    bare_unexp = {f"{c}/{w}": unexplained(q, n) for (c, w), (q, n) in bare_cells.items()}
    structural = {
        "finding": finding, "present": present, "class": tc, "window": tw,
        "unexplained_rms_pct_of_R0": top_c["unexplained_rms"],
        "present_by": ("structural term" if sel_struct else "threshold" if present else None),
        "term": term,
        "cells": cells, "sensor_classes": {f"{m}_{j}": classes[(m, j)]
                                           for m, j in data.channels},
        "base_gap": {**_top(bare_unexp), "note": "the bare simulator (scale only) before any "
                     "refit or effect: the largest noise-corrected residual RMS cell"},
        "rules": {"mse_factor": STRUCT_MSE_FACTOR, "min_unexplained_pct": STRUCT_MIN_PCT,
                  "noise_floor_pct": sigma},
        "model": "final fit on all trials (refitted parameters re-simulated) minus the data, "
                 "t >= 5 s; unexplained = sqrt(max(MSE - noise_floor**2, 0)); heldout_*: the "
                 "same for the leave-one-trial-out fold fits; when the structural term is "
                 "accepted, class/window/unexplained come from term.best_refit instead (the "
                 "data minus the best joint refit of every refittable parameter with the "
                 "accepted effects, without the term)"}
    _, mse_no_par = _cv(model, tuple(sel_eff), folds)
    _, mse_no_eff = _cv(model, tuple(sel_par), folds)
    gaps = {
        "parameters": {"selected": [_name(n) for n in sel_par],
                       "heldout_rms_without": float(np.sqrt(mse_no_par.mean())),
                       "heldout_rms_with": float(np.sqrt(final_mse.mean())),
                       "where": par_where if sel_par else None,
                       "shapley": float(shap.get(PARAM_GROUP, 0.0))},
        "effects": {"selected": sel_eff,
                    "heldout_rms_without": float(np.sqrt(mse_no_eff.mean())),
                    "heldout_rms_with": float(np.sqrt(final_mse.mean())),
                    "where": eff_where if sel_eff else None},
        "structural": {"finding": finding, "present": present,
                       "term_accepted": sel_struct,
                       "heldout_rms_without": (struct_rec["heldout_rms_before"]
                                               if sel_struct else None),
                       "heldout_rms_final": float(np.sqrt(final_mse.mean())),
                       "where": str_where if sel_struct else None,
                       "shapley": float(shap.get(STRUCTURE, 0.0)),
                       "noise_floor": sigma},
        "base_mismatch": base_where,
        "note": "heldout_rms_without: the selected set minus the group (refitted, leave one "
                "trial out); where: the sensor class and window the group changes most; "
                "base_mismatch: where the refitted base differs from the parameter file's"}
    refitted = {
        "candidates": list(pnames), "selected": sel_par,
        "summary": ", ".join(_name(n) for n in sel_par) or "none",
        "parameters": par_rec, "compression": comp_rec,
        "shapley_group": float(shap.get(PARAM_GROUP, 0.0)),
        "linearisation_check": lin_check,
        "sensitivity_seconds": sens.seconds if sens is not None else 0.0,
        "method": ("each parameter a factor f in FACTOR_BOUNDS on the parameter file; the "
                   "traces expanded to second order in log f from central differences at "
                   f"log f = +-{rf.FD_STEP} (mechanical parameters), A exact, the compression "
                   "reading a discrete choice re-evaluated on the same trajectories; "
                   "competing with the effects in the same forward selection")}
    seconds = time.perf_counter() - t_start
    rec = {
        "selected_effects": sel_eff,
        "verdict": ", ".join(sel_eff) if sel_eff else "none",
        "verdict_parameters": refitted["summary"],
        "refitted_parameters": refitted,
        "structural": structural,
        "gaps": gaps,
        "effects": eff_rec,
        "localisation": loc,
        "noise_floor": {"rms_pct_of_R0": sigma, "method": "trial-to-trial RMS about the "
                        "mean of the trials on the simulation grid, t >= 5 s, (n - 1) dof"},
        "heldout": {"base_rms": float(np.sqrt(base_mse.mean())),
                    "final_rms": float(np.sqrt(final_mse.mean())),
                    "base_rms_per_fold": np.sqrt(base_mse).tolist(),
                    "final_rms_per_fold": np.sqrt(final_mse).tolist(),
                    "shrinkage": shrink, "path": path,
                    "shrinkage_note": "each accepted effect or parameter: the selected set "
                                      "without it vs with it; path: in the order of selection"},
        "shapley_unit": "(% of R0)^2 of mean held-out MSE reduction from the bare simulator",
        "forward_selection": steps,
        "final_fit": {"scale_pct_per_sim_unit": final.scale,
                      "params": {e: v.tolist() for e, v in final.params.items()
                                 if e in fx.NAMES},
                      "parameter_factors": {n: math.exp(v) for n, v in th_final.items()},
                      "compression": final.mode or (sens.mode0 if sens else
                                                    params.sensor.compression)},
        "rules": {"min_gap_fraction": MIN_GAP_FRACTION, "min_noise_fraction": MIN_NOISE_FRACTION,
                  "min_reduction_abs_pct2": MIN_REDUCTION_ABS, "score_from_s": SCORE_FROM_S,
                  "folds": "leave one trial out",
                  "significance": {"replicates": BOOT_REPLICATES,
                                   "family_alpha_per_step": BOOT_FAMILY_ALPHA,
                                   "fold_variance_factor": FOLD_VARIANCE_FACTOR,
                                   "block_corr_times": BLOCK_CORR_TIMES,
                                   "min_block_samples": MIN_BLOCK_SAMPLES,
                                   "max_block_fraction": MAX_BLOCK_FRACTION,
                                   "seed": BOOT_SEED,
                                   "corr_time_s": null.corr_time_s,
                                   "block_s": null.block_s},
                  "structural": structural["rules"]},
        "protocol": protocol.name, "trials": list(data.trials),
        "channels": [list(c) for c in data.channels],
        "samples_outside_protocol": data.n_outside,
        "seconds": seconds,
    }
    bad = []
    rec = _finite(rec, "", bad)
    rec["non_finite_replaced"] = bad
    return Diagnosis(record=rec, base=base, data=data, scale=scale, final=final_pred)
