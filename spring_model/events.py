"""The paper's event metric (Sec. IV-C): a straight line is fitted (least squares) to a
signal over the ``fit_s`` = 2 s before an event at t_e, i.e. the samples with
t_e - fit_s <= t <= t_e, and extrapolated; the event's *excess* is the mean of
(signal - line) over the samples in the window after the event, t_e < t <= t_end.

For the validation sequence: inflation at 34 s with window (34, 48] s, deflation at 48 s
with window (48, 62] s. A signal that is a line plus a step of height h right after t_e has
excess exactly h.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InputError

FIT_SECONDS = 2.0   # [s] the paper's pre-event fit window


@dataclass(frozen=True)
class EventExcess:
    """excess : (...) mean signal - line over the window (signal units);
    slope : (...) [units / s]; intercept : (...) line value at t_e;
    n_fit, n_window : samples used."""
    excess: np.ndarray
    slope: np.ndarray
    intercept: np.ndarray
    t_event: float
    t_end: float
    n_fit: int
    n_window: int

    def line(self, t):
        """The fitted line at times t (T,) -> (T, ...)."""
        t = np.asarray(t, dtype=float)
        return self.intercept[None, ...] + self.slope[None, ...] * (
            t - self.t_event).reshape((-1,) + (1,) * np.ndim(self.slope))


def event_excess(t, y, t_event: float, t_end: float, fit_s: float = FIT_SECONDS) -> EventExcess:
    """Excess of y over the pre-event line in (t_event, t_end].

    t : (T,) [s], increasing; y : (T,) or (T, K) signals. Returns arrays of shape () or (K,).
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.ndim != 1 or y.shape[:1] != t.shape:
        raise InputError(f"signal has shape {y.shape} for times {t.shape}; expected (T,) or "
                         "(T, K) with T time samples")
    if not t_end > t_event:
        raise InputError(f"event window end {t_end} s: expected > event time {t_event} s")
    tol = 1e-9 * max(1.0, abs(t_event))
    fit = (t >= t_event - fit_s - tol) & (t <= t_event + tol)
    win = (t > t_event + tol) & (t <= t_end + tol)
    if fit.sum() < 2:
        raise InputError(f"event at {t_event} s: {int(fit.sum())} samples in the {fit_s} s "
                         "before it; expected at least 2")
    if not win.any():
        raise InputError(f"event at {t_event} s: no samples in ({t_event}, {t_end}] s")
    tf = t[fit] - t_event
    X = np.column_stack([np.ones_like(tf), tf])
    yf = y[fit].reshape(fit.sum(), -1)
    coef, *_ = np.linalg.lstsq(X, yf, rcond=None)            # (2, K)
    tw = t[win] - t_event
    line = coef[0][None, :] + coef[1][None, :] * tw[:, None]
    ex = (y[win].reshape(win.sum(), -1) - line).mean(axis=0)
    shape = y.shape[1:]
    return EventExcess(excess=ex.reshape(shape), slope=coef[1].reshape(shape),
                       intercept=coef[0].reshape(shape), t_event=float(t_event),
                       t_end=float(t_end), n_fit=int(fit.sum()), n_window=int(win.sum()))
