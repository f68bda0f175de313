"""Files of ``foamsim paper-check``: paper_check.json and two figures (matplotlib, Agg)."""
from __future__ import annotations

import numpy as np

from studies.paper_check import PaperCheck
from spring_model.params import COMPRESSIONS

from .figures import _plt

SHOWN = ("a", "b", "c", "d", "a+b", "a+c", "a+b+c", "a+b+c+d")


def write_outputs(tmp, res: PaperCheck) -> list[str]:
    (tmp / "paper_check.json").write_text(res.to_json())
    plot_counts(tmp / "paper_check_statements.png", res)
    plot_design(tmp / "paper_check_design.png", res)
    figs = ["paper_check_statements.png", "paper_check_design.png"]
    if res.mechanism:
        plot_mechanism(tmp / "paper_check_mechanism.png", res)
        figs.append("paper_check_mechanism.png")
    return figs


def plot_mechanism(path, res: PaperCheck, A: float = 1.3):
    """Rows: the default parameters and each reading's best point; columns: the readings.
    The listener's facing sensor split into Eq. (1)'s parts (|stretch|, linear weighting, and
    A x compression), and the mean of its other five sensors, each minus its mean over the
    first 5 s; events shaded. Statement (a) needs the facing total below 0 at the end."""
    plt = _plt()
    rows = list(res.mechanism)
    fig, axes = plt.subplots(len(rows), len(COMPRESSIONS), figsize=(15, 3.0 * len(rows)),
                             dpi=100, sharex=True, squeeze=False)
    for i, key in enumerate(rows):
        m = res.mechanism[key]
        t = np.asarray(m["time"])
        rest = t <= 5.0 + 1e-9
        st_f = np.asarray(m["stretch_linear"]["facing"])
        st_o = np.asarray(m["stretch_linear"]["others_mean"])
        for j, c in enumerate(COMPRESSIONS):
            ax = axes[i, j]
            cf = A * np.asarray(m["compression_at_A1"][c]["facing"])
            co = A * np.asarray(m["compression_at_A1"][c]["others_mean"])
            base = lambda y: y - y[rest].mean()
            ax.plot(t, base(st_f), color="C0", lw=1, label="facing: |stretch|")
            ax.plot(t, base(cf), color="C1", lw=1, label=f"facing: {A:g} x compression")
            ax.plot(t, base(st_f + cf), color="k", lw=1.6, label="facing: output")
            ax.plot(t, base(st_o + co), color="C2", lw=1.2, ls="--",
                    label="other five: mean output")
            ax.axvspan(34, 48, color="C3", alpha=0.07)
            ax.axvspan(48, 62, color="C0", alpha=0.07)
            ax.axhline(0, color="0.5", lw=0.6)
            ax.set_title(f"{key.replace('_', ' ')} point, reading {c}", fontsize=9)
            if j == 0:
                ax.set_ylabel("change from rest [sim. units]")
            if i == len(rows) - 1:
                ax.set_xlabel("time [s] (inflation 34-48 s, deflation 48-62 s)")
    axes[0, 0].legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_counts(path, res: PaperCheck):
    """How many design points meet each statement (and combination) per compression reading,
    at the paper's choice (linear, A = 1.3) and for any weighting and A."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4), dpi=120, sharey=True)
    x = np.arange(len(SHOWN))
    w = 0.8 / len(COMPRESSIONS)
    for ax, key, title in ((axes[0], "at_paper_choice", "linear, A = 1.3 (statement g)"),
                           (axes[1], "any_weighting_and_A", "any weighting, any A in [0, 3]")):
        for k, c in enumerate(COMPRESSIONS):
            n = res.counts[c]["points"]
            v = [100.0 * res.counts[c][key][s] / n for s in SHOWN]
            ax.bar(x + (k - 1) * w, v, w, label=c)
        ax.set_xticks(x, SHOWN)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("statements met together")
    axes[0].set_ylabel("% of design points")
    axes[0].legend(title="compression reading", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_design(path, res: PaperCheck):
    """Per reading, at (g): the facing sensor's deflation excess against the listener
    average's inflation excess, both over the facing sensor's inflation excess; points
    meeting (a) and (c) marked. (b) needs x > 0 and the average's fall after deflation."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(COMPRESSIONS), figsize=(15, 4.5), dpi=110)
    for ax, c in zip(axes, COMPRESSIONS):
        rows = [p[c] for p in res.points]
        fi = np.array([r["facing_inflate"] or np.nan for r in rows])
        xs = np.array([r["average_inflate"] if r["average_inflate"] is not None else np.nan
                       for r in rows]) / np.abs(fi)
        ys = np.array([r["facing_deflate"] if r["facing_deflate"] is not None else np.nan
                       for r in rows]) / np.abs(fi)
        ok = np.array([r["a"] and r["c"] for r in rows])
        b = np.array([r["b"] for r in rows])
        ax.scatter(xs[~ok], ys[~ok], s=8, c="0.6", label="(a) or (c) fails")
        ax.scatter(xs[ok & ~b], ys[ok & ~b], s=14, c="C0", label="(a), (c); not (b)")
        ax.scatter(xs[ok & b], ys[ok & b], s=20, c="C3", label="(a), (b), (c)")
        ax.axvline(0, color="k", lw=0.6)
        ax.axhline(0, color="k", lw=0.6)
        ax.set_title(f"compression = {c}", fontsize=10)
        ax.set_xlabel("listener average inflation excess / facing")
        ax.set_ylabel("facing deflation excess / facing inflation")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
