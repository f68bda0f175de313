"""The normalised logs on the simulation's grid, and the protocol's time windows."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..logs import SensorLogs
from .rules import SCORE_FROM_S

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


def _at_grid(a, data: Data, k: int):
    """a (T, P) channel-independent, at trial k's samples (N_k, P)."""
    C = len(data.channels)
    j = data.fi[k] // C
    w = data.w[k][:, None]
    return (1 - w) * a[j] + w * a[np.minimum(j + 1, len(a) - 1)]
