"""Files of ``foamsim paper-check``: paper_check.json and two figures (matplotlib, Agg)."""
from __future__ import annotations

import numpy as np

from spring_model.paper_check import PaperCheck
from spring_model.params import COMPRESSIONS

from .figures import _plt

SHOWN = ("a", "b", "c", "d", "a+b", "a+c", "a+b+c", "a+b+c+d")


def write_outputs(tmp, res: PaperCheck) -> list[str]:
    (tmp / "paper_check.json").write_text(res.to_json())
    plot_counts(tmp / "paper_check_statements.png", res)
    plot_design(tmp / "paper_check_design.png", res)
    return ["paper_check_statements.png", "paper_check_design.png"]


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
