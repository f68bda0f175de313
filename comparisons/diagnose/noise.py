"""The noise floor and the block bootstrap of the trials' noise behind ``significant``."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..logs import R0_SECONDS
from .data import Data
from .rules import (BLOCK_CORR_TIMES, BOOT_REPLICATES, BOOT_SEED, FOLD_VARIANCE_FACTOR,
                    MAX_BLOCK_FRACTION, MIN_BLOCK_SAMPLES, SCORE_FROM_S)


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


def significance(model, null: NullNoise, fits_before, fits_after,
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

