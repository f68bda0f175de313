"""Figures, the render and the markdown table of the validation sequence (Fig. 4b):
application code, fed by ``studies.validation`` records."""
from __future__ import annotations

import numpy as np

from spring_model.params import COMPRESSIONS, WEIGHTINGS
from spring_model.sensors import sensor_readings
from studies.validation import OTHERS_FRACTION, PAPER_A, ValidationRecord, ValidationResult

from .figures import _plt


def traces_csv(result: ValidationResult) -> str:
    """All variants' listener traces: time_s,weighting,compression,sensor,value (A as run)."""
    t = result.record.listener_trace.time
    lines = ["time_s,weighting,compression,sensor,value"]
    for (w, c), out in result.traces.items():
        for k, tk in enumerate(t):
            for j in range(out.shape[1]):
                lines.append(f"{tk:.4f},{w},{c},{j},{out[k, j]:.10g}")
    return "\n".join(lines) + "\n"


def plot_fig4b(path, result: ValidationResult, weighting=None, compression=None, ax=None):
    """Fig. 4b: the listener's six sensors (facing sensor red), the average thick black,
    the pre-event fits of the average dotted over their windows."""
    plt = _plt()
    record = result.record
    weighting = weighting or record.params.weighting
    compression = compression or record.params.compression
    out = result.traces[(weighting, compression)]
    t = np.asarray(record.listener_trace.time)
    v = record.variants.get(weighting, compression)
    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(8, 4.5), dpi=130)
    face = record.facing_sensor
    others = iter(["C0", "C1", "C2", "C4", "C6", "C8"])     # no red but the facing sensor
    for j in range(out.shape[1]):
        ax.plot(t, out[:, j], color="red" if j == face else next(others),
                lw=1.6 if j == face else 1,
                label=f"sensor {j}" + (" (facing active)" if j == face else ""))
    avg = out.mean(axis=1)
    ax.plot(t, avg, color="k", lw=3, label="average")
    for name in ("inflate", "deflate"):
        e = record.events[name]
        f = getattr(v.fit, name)
        tt = np.linspace(e.time_s - 2.0, e.window_end_s, 50)
        ax.plot(tt, f.intercept + f.slope * (tt - e.time_s), "k:", lw=1.5)
        ax.axvline(e.time_s, color="grey", lw=0.8, ls="--")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("sensor output [sim. units]")
    ax.set_title(f"{weighting} / {compression}, A = {record.params.A}: inflate "
                 f"{v.inflate_excess:+.2f}, deflate {v.deflate_excess:+.2f}", fontsize=9)
    if own:
        ax.legend(ncol=4, fontsize=7, loc="best", framealpha=0.85)
        fig.tight_layout()
        fig.savefig(path)
        plt.close(fig)


def plot_variants(path, result: ValidationResult):
    plt = _plt()
    record = result.record
    comps = [record.params.compression] + [
        c for c in COMPRESSIONS if c != record.params.compression]
    fig, axes = plt.subplots(len(comps), 3, figsize=(15, 7), dpi=110, sharex=True)
    for i, c in enumerate(comps):
        for k, w in enumerate(WEIGHTINGS):
            plot_fig4b(None, result, w, c, ax=axes[i, k])
    axes[0, 0].legend(ncol=2, fontsize=6, loc="upper left")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_A_sweep(path, record: ValidationRecord):
    plt = _plt()
    sw = record.A_sweep
    A = np.array(sw.A)
    comps = list(sw.tables)
    fig, axes = plt.subplots(2, len(comps), figsize=(12, 7), dpi=110, squeeze=False)
    for i, c in enumerate(comps):
        for k, w in enumerate(WEIGHTINGS):
            d = sw.tables[c][w]
            ok = np.array(d.all_criteria)
            ax = axes[0, i]
            ax.plot(A, d.inflate_excess, f"C{k}-", label=f"{w} inflate")
            ax.plot(A, d.deflate_excess, f"C{k}--", label=f"{w} deflate")
            ax.plot(A[ok], np.array(d.inflate_excess)[ok], f"C{k}o", ms=4)
            ax2 = axes[1, i]
            r = np.array([np.nan if v is None else v for v in d.worst_other_over_facing])
            ax2.plot(A, r, f"C{k}-", label=w)
        axes[0, i].axhline(0, color="k", lw=0.5)
        axes[0, i].axvline(PAPER_A, color="grey", ls=":")
        axes[0, i].set_title(f"compression: {c} (dots: all four criteria true)", fontsize=9)
        axes[0, i].set_ylabel("excess of the average [sim. units]")
        axes[1, i].axhline(OTHERS_FRACTION, color="k", ls=":", lw=1)
        axes[1, i].axvline(PAPER_A, color="grey", ls=":")
        axes[1, i].set_ylabel("max other / facing sensor (inflation excess)")
        axes[1, i].set_xlabel("A")
        axes[1, i].set_ylim(-2, 2)
        axes[0, i].legend(fontsize=7)
        axes[1, i].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def summary_lines(record: ValidationRecord) -> list[str]:
    """The variant table (markdown) of a validation.json record."""
    lines = ["| variant | inflate excess | deflate excess | ratio | avg up | avg down | "
             "facing rises | others flat/fall (worst other/facing) |", "|---|---|---|---|---|---|---|---|"]
    vs = record.variants
    items = [(f"{w}/{record.params.compression}", vs.by_weighting[w]) for w in WEIGHTINGS]
    oc = next(iter(vs.other_compressions))
    items += [(f"{w}/{oc}", vs.other_compressions[oc][w]) for w in WEIGHTINGS]
    for name, v in items:
        r = v.ratio_deflate_over_inflate
        wr = v.numbers.worst_other_over_facing
        lines.append(f"| {name} | {v.inflate_excess:+.3f} | {v.deflate_excess:+.3f} | "
                     f"{r:+.3f} | {v.average_up_during_inflation} | "
                     f"{v.average_down_after_deflation} | {v.facing_sensor_rises} "
                     f"({v.numbers.facing_sensor_inflate_excess:+.3f}) | "
                     f"{v.others_flat_or_fall} ({wr:+.2f}) |")
    return lines


RENDER_TIME_S = 45.0   # the cluster render (cf. Fig. 1b): active module fully inflated


def write_outputs(tmp, result: ValidationResult, *, render=True) -> list[str]:
    """Write validation.json, the CSV and figures (and, with ``render``, a pyvista render of
    the cluster at RENDER_TIME_S, cf. Fig. 1b) into ``tmp``; returns the figure names."""
    record = result.record
    (tmp / "validation.json").write_text(result.to_json())
    (tmp / "listener_traces.csv").write_text(traces_csv(result))
    plot_fig4b(tmp / "fig4b_listener.png", result)
    plot_variants(tmp / "validation_variants.png", result)
    plot_A_sweep(tmp / "validation_A_sweep.png", record)
    figs = ["fig4b_listener.png", "validation_variants.png", "validation_A_sweep.png"]
    if render:
        from .render import render_sheet
        t = np.asarray(record.listener_trace.time)
        k = int(np.argmin(np.abs(t - RENDER_TIME_S)))
        net, x, lv = result.network, result.x[k], result.levels[k]
        params = result.params
        out = sensor_readings(x, net, lv, params).output
        render_sheet(tmp / "render_cluster.png", x, net, out, window_size=(900, 800),
                     title=f"t = {t[k]:.1f} s: module {record.active_module} inflated "
                           f"(level {lv[record.active_module]:.2f})")
        figs.append("render_cluster.png")
    return figs
