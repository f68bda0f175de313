"""Figures of the comparison (thin adapters: matplotlib and pyvista are imported here only).

- ``error_map.png``: |Eq. 1 output error| per sensor (columns: module x 6 + sensor) and
  configuration (rows; withheld ones marked), relative to the FEM output's RMS.
- ``error_vs_level.png``: output and membrane-strain errors against the module's level and
  the level difference to the neighbour, by sensor class (withheld set).
- ``bound.png``: withheld RMS and max error per quantity, calibrated vs uncalibrated.
- ``output_error_by_A.png``: the Eq. (1) output error against A per compression reading.
- ``render_<id>.png``: the spring network coloured by sensor output beside the FEM's
  maximum principal strain on its deformed mesh (pyvista, off screen).
"""
from __future__ import annotations

import os

import numpy as np

from comparisons.bound.metrics import entry_errors
from comparisons.bound.quantities import CLASSES


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def error_map(path, err_map: dict, held: list, norm: float):
    plt = _plt()
    ids = list(err_map)
    width = max(e.size for e in err_map.values())
    img = np.full((len(ids), width), np.nan)
    for r, i in enumerate(ids):
        e = np.abs(err_map[i]).ravel() / norm
        img[r, :len(e)] = e
    fig, ax = plt.subplots(figsize=(12, 0.28 * len(ids) + 2), dpi=110)
    im = ax.imshow(img, aspect="auto", cmap="magma", interpolation="nearest")
    ax.set_yticks(range(len(ids)))
    ax.set_yticklabels([f"{i}  [withheld]" if i in held else i for i in ids], fontsize=7)
    ax.set_xlabel("module x 6 + sensor")
    ax.set_title("|spring - FEM| Eq. (1) output per sensor, / RMS of the FEM output")
    fig.colorbar(im, ax=ax, label="relative error")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def error_vs_level(path, held_q, ref_q, contexts):
    plt = _plt()
    fig, axes = plt.subplots(2, 2, figsize=(11, 8), dpi=110)
    colours = {0: "tab:blue", 1: "tab:green", 2: "tab:red"}
    for row, q in enumerate(("output", "membrane_strain")):
        for (cid, ctx), m, r in zip(contexts, held_q, ref_q):
            e = entry_errors(m[q], r[q])
            for k in range(3):
                sel = (ctx["sensor_class"] == k) & ~np.isnan(e)
                axes[row, 0].scatter(ctx["level"][sel], e[sel], s=6, color=colours[k],
                                     alpha=0.6)
                d = ctx["level_difference"][sel]
                axes[row, 1].scatter(d, e[sel], s=6, color=colours[k], alpha=0.6)
        axes[row, 0].set_xlabel("module level s")
        axes[row, 1].set_xlabel("neighbour level - module level")
        for a in axes[row]:
            a.set_ylabel(f"{q} error (spring - FEM)")
            a.axhline(0, color="k", lw=0.5)
    for k, c in colours.items():
        axes[0, 0].scatter([], [], color=c, label=CLASSES[k])
    axes[0, 0].legend()
    fig.suptitle("withheld set, calibrated spring model")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def bound_bars(path, bound: dict, quantities):
    plt = _plt()
    models = [("withheld", "calibrated"), ("uncalibrated", "defaults")] + (
        [("uncalibrated_loadcell", "load cell")] if bound.get("uncalibrated_loadcell") else [])
    fig, axes = plt.subplots(1, len(quantities), figsize=(3 * len(quantities), 4), dpi=110)
    for a, q in zip(np.atleast_1d(axes), quantities):
        for k, (key, label) in enumerate(models):
            st = bound[key][q]
            a.bar(k - 0.2, st["rms"] or 0, 0.4, color="tab:blue", label="RMS" if k == 0 else None)
            a.bar(k + 0.2, st["max"] or 0, 0.4, color="tab:orange",
                  label="max" if k == 0 else None)
        a.set_xticks(range(len(models)))
        a.set_xticklabels([m[1] for m in models], rotation=30, fontsize=8)
        a.set_title(q, fontsize=9)
    np.atleast_1d(axes)[0].legend(fontsize=8)
    fig.suptitle("withheld-set error of the spring model vs the FEM")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def output_by_A(path, by_A: dict, headline: dict):
    """Eq. (1) output error (RMS / RMS of the FEM output) against A for every spring-model
    reading; the FEM side reads |stretch| + A max(squeeze, 0). Nothing is fitted."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=110)
    for mode, d in by_A.items():
        y = [np.nan if v is None else v for v in d["rms_relative"]]
        ax.plot(d["A"], y, label=mode + (" (default)" if mode == headline["compression"] else ""))
    ax.axvline(headline["A"], color="k", lw=0.6, ls="--")
    ax.set_xlabel("A (weight of compression in Eq. 1)")
    ax.set_ylabel("withheld output error RMS / FEM output RMS")
    ax.set_title("Eq. (1) output error vs A, every fold's withheld family", fontsize=10)
    ax.legend(title="spring-model reading", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def render_side_by_side(path, x, network, output, fem_npz, *, title=""):
    """Spring network coloured by sensor output | FEM max principal strain (deformed mesh)."""
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista as pv
    from .render import sheet_polydata
    pv.OFF_SCREEN = True
    tri, lines = sheet_polydata(x, network, output, "sensor output")
    d = np.load(fem_npz)
    fp = np.column_stack([d["points"], np.zeros(len(d["points"]))])
    fem = pv.PolyData(fp, np.column_stack([np.full(len(d["triangles"]), 3),
                                           d["triangles"]]).ravel())
    fem.cell_data["max principal strain"] = d["max_principal_strain"]
    lo, hi = float(np.min(output)), float(np.max(output))
    mid = 0.5 * (lo + hi)
    if hi - lo < 0.02 * abs(mid):        # near-uniform output: show +-1 % around it
        lo, hi = mid - 0.01 * abs(mid), mid + 0.01 * abs(mid)
    flo, fhi = np.percentile(d["max_principal_strain"], [1, 99])
    pl = pv.Plotter(off_screen=True, shape=(1, 2), window_size=[1800, 850])
    try:
        pl.set_background("white")
        pl.subplot(0, 0)
        pl.add_mesh(tri, scalars="sensor output", cmap="viridis", clim=[lo, hi],
                    scalar_bar_args={"title": "spring: Eq. 1 output", "color": "black"})
        pl.add_mesh(lines, color="black", line_width=1.0)
        pl.add_text(f"spring model  {title}", font_size=10, color="black")
        pl.view_xy()
        pl.enable_parallel_projection()
        pl.subplot(0, 1)
        pl.add_mesh(fem, scalars="max principal strain", cmap="magma", clim=[flo, fhi],
                    scalar_bar_args={"title": "FEM: max principal strain", "color": "black"})
        pl.add_text("FEM reference (colour range: 1st-99th percentile)", font_size=10,
                    color="black")
        pl.view_xy()
        pl.enable_parallel_projection()
        pl.screenshot(str(path))
    finally:
        pl.close()
    return path
