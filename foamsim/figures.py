"""Matplotlib figures of spring-model results (application code; matplotlib is imported
only inside these functions, with the Agg backend)."""
from __future__ import annotations

import numpy as np

from spring_model.network import Network


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def plot_network(path, x, network: Network, values, *, title="", label="sensor output"):
    """Modules as hexagons coloured by ``values`` (M,), perimeter nodes as dots."""
    plt = _plt()
    from matplotlib.collections import PolyCollection
    fig, ax = plt.subplots(figsize=(8, 6), dpi=120)
    polys = x[network.perimeter]
    pc = PolyCollection(polys, array=np.asarray(values), cmap="viridis", edgecolors="k",
                        linewidths=0.3)
    ax.add_collection(pc)
    c = x[network.centre]
    seg = np.stack([np.repeat(c[:, None], 6, 1), polys], axis=2).reshape(-1, 2, 2)
    from matplotlib.collections import LineCollection
    ax.add_collection(LineCollection(seg, colors="w", linewidths=0.2, alpha=0.6))
    ax.autoscale()
    ax.set_aspect("equal")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_title(title)
    fig.colorbar(pc, ax=ax, label=label)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_sensor_trace(path, t, outputs, *, title="", highlight=0, events=()):
    """Six sensor traces (T, 6) of one module; ``highlight`` in red; the mean thick."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=120)
    for j in range(outputs.shape[1]):
        ax.plot(t, outputs[:, j], color="red" if j == highlight else f"C{j}",
                lw=1.5 if j == highlight else 1.0, label=f"sensor {j}")
    ax.plot(t, outputs.mean(axis=1), color="k", lw=3, label="average")
    for e in events:
        ax.axvline(e, color="grey", ls=":", lw=1)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("sensor output [sim. units]")
    ax.set_title(title)
    ax.legend(ncol=4, fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_loadcell(path, rec):
    """Force against plate travel per level (left) and k against level (right)."""
    plt = _plt()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4), dpi=120)
    comp = np.asarray(rec["compression"], dtype=float)
    if comp.ndim == 1:                      # one travel grid shared by every level
        comp = np.broadcast_to(comp, (len(rec["levels"]), len(comp)))
    for s, d, f in zip(rec["levels"], comp, rec["force"]):
        a1.plot(d, f, "o-", ms=3, label=f"level {s:.2f}")
    a1.set_xlabel("plate travel [mm]")
    a1.set_ylabel("force [N]")
    a1.legend(fontsize=7)
    a2.plot(rec["levels"], rec["k_module"], "s-", label="module k(s)")
    a2.axhline(rec["k_membrane"], color="grey", ls="--", label="membrane k_m")
    a2.set_xlabel("inflation level s")
    a2.set_ylabel("spring constant [N/mm]")
    a2.set_title(f"{rec['model']} model")
    a2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
