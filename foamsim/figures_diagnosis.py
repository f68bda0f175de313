"""PNG figures of a diagnosis (application code, fed by ``comparisons.diagnose``)."""
from __future__ import annotations

import numpy as np

from comparisons.diagnose import Diagnosis, DiagnosisRecord

from .figures import _plt


def plot_channels(path, dg: Diagnosis):
    """Real (each trial, thin; their mean, black) vs scaled simulation (paper scale) vs
    simulation with the accepted effects (final fit on all trials), one panel per channel."""
    plt = _plt()
    rec = dg.record
    base, data = dg.base, dg.data
    C = len(data.channels)
    fig, axes = plt.subplots(C, 1, figsize=(9, 2.0 * C + 0.6), dpi=110, sharex=True,
                             squeeze=False)
    sel = rec.selected_effects
    for c, (m, s) in enumerate(data.channels):
        ax = axes[c, 0]
        Ys = []
        for k in range(len(data.trials)):
            msk = data.ch[k] == c
            ax.plot(data.t[k][msk], data.y[k][msk], color="0.6", lw=0.5)
            Ys.append(np.interp(base.t, data.t[k][msk], data.y[k][msk]))
        ax.plot(base.t, np.mean(Ys, axis=0), color="k", lw=1.0, label="real (mean of trials)")
        ax.plot(base.t, dg.scale * base.d[:, c], color="tab:blue", ls="--", lw=1.0,
                label="simulated (paper scale)")
        par = rec.verdict_parameters
        ax.plot(base.t, dg.final[:, c], color="tab:red", lw=1.0,
                label="simulated + " + ("+".join(sel) if sel else "none")
                + ("" if par == "none" else f"; refitted: {par}"))
        ax.set_ylabel(f"m{m} s{s}\n% of R0")
    axes[0, 0].legend(fontsize=7, loc="upper left")
    axes[-1, 0].set_xlabel("time [s]")
    st = rec.structural.get("finding")
    fig.suptitle(f"diagnosis: {rec.verdict} (module, sensor = ours; paper sensor = ours + 1)"
                 + (f"\nstructural: {st}" if st else ""), fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_localisation(path, rec: DiagnosisRecord):
    """Heatmap of the residual RMS (real - scaled simulation) per channel and window."""
    plt = _plt()
    loc = rec.localisation
    wins = list(loc["windows"])
    chans = list(loc["residual_rms"])
    A = np.array([[np.nan if loc["residual_rms"][c][w] is None else loc["residual_rms"][c][w]
                   for w in wins] for c in chans])
    fig, ax = plt.subplots(figsize=(1.3 * len(wins) + 2, 0.5 * len(chans) + 1.5), dpi=110)
    im = ax.imshow(A, cmap="magma", aspect="auto")
    for i in range(A.shape[0]):
        for j in range(A.shape[1]):
            if np.isfinite(A[i, j]):
                ax.text(j, i, f"{A[i, j]:.2g}", ha="center", va="center", fontsize=7,
                        color="w" if A[i, j] < 0.6 * np.nanmax(A) else "k")
    ax.set_xticks(range(len(wins)), wins, fontsize=8)
    ax.set_yticks(range(len(chans)), [f"m{c.replace('_', ' s')}" for c in chans], fontsize=8)
    fig.colorbar(im, ax=ax, label="residual RMS [% of R0]")
    ax.set_title("where the gap lies (real - scaled simulation)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
