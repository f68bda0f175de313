"""``foamsim validate``: the paper's validation sequence (Sec. IV-C, Fig. 4b) and its criteria.

One simulation of the protocol (default ``validation7``) is run; the sensor variants (sigma
``linear`` / ``unweighted`` / ``local``, compression ``vector`` / ``magnitude``) and the A
sweep change only the sensor model, not the mechanics, so they are all evaluated on the same
equilibria. Eq. (1)'s output is |stretch| + A |compression| with both terms independent of
A, so output(A) = stretch_part + A * compression_part(A = 1) exactly; the A sweep uses that
(``tests/spring_model/test_validation.py`` checks it against a direct evaluation).

Criteria (the paper's "best match", thresholds fixed here before any run, raw numbers beside
every boolean; see docs/experiments.md):
- ``average_up_during_inflation``: the listener average's inflation excess > 0
- ``average_down_after_deflation``: its deflation excess < 0
- ``facing_sensor_rises``: the inflation excess of the sensor facing the active module > 0
- ``others_flat_or_fall``: every other sensor's inflation excess < 10 % of the facing one's
"""
from __future__ import annotations

import sys
import time
import warnings

import numpy as np

from .errors import InputError
from .events import event_excess
from .params import COMPRESSIONS, WEIGHTINGS
from .protocol import load_protocol, run_protocol
from .sensors import sensor_readings

OTHERS_FRACTION = 0.10       # "flat or falling": inflation excess < 10 % of the facing sensor's
SIGN_THRESHOLD = 0.0         # "up" means excess > 0, "down" excess < 0 (simulator units)
A_VALUES = tuple(round(0.1 * k, 10) for k in range(31))   # 0, 0.1, ..., 3.0
PAPER_A = 1.3
R0_SECONDS = 5.0             # hardware normalisation: R0 = mean of the first 5 s (Fig. 4a)
UNRECORDED_SENSOR = 4        # the paper's sensor 5 (ours 4) was not recorded on hardware
PAPER = {"simulator": {"inflate": 12.7, "deflate": -33.0, "unit": "simulator units"},
         "hardware": {"inflate": 18.0, "deflate": -8.0, "unit": "% of R0"}}


def _event(protocol, name):
    for e in protocol.events:
        if e.name == name:
            return e
    raise InputError(f"protocol {protocol.name}: no event named {name!r}; validate needs "
                     "'inflate' and 'deflate' events")


def active_and_facing(protocol, net):
    """The active module (that of the first command) and the listener's sensor facing it."""
    if not protocol.commands:
        raise InputError(f"protocol {protocol.name}: no commands; expected an active module")
    active = int(protocol.commands[0][1])
    nb = net.neighbour[protocol.listener]
    hit = np.flatnonzero(nb == active)
    if active < 0 or not len(hit):
        raise InputError(f"protocol {protocol.name}: active module {active} does not touch the "
                         f"listener {protocol.listener}; expected a neighbour")
    return active, int(hit[0])


def listener_parts(net, log, params, listener, weighting, compression):
    """(T, 6) stretch part |stretch| and compression part at A = 1 of the listener's sensors."""
    p1 = params.replace(sensor={"A": 1.0, "weighting": weighting, "compression": compression})
    st, cp = [], []
    for x, lv in zip(log.x, log.levels):
        rd = sensor_readings(x, net, lv, p1)
        cp.append(rd.compression_magnitude[listener])
        st.append(rd.output[listener] - rd.compression_magnitude[listener])
    return np.array(st), np.array(cp)


def percent_of_r0(t, out):
    """Hardware processing (Fig. 4a): per sensor 100 (R - R0) / R0, R0 = mean of the first
    5 s; then the unweighted average over sensors. out (T, K) -> (T,)."""
    r0 = out[t <= R0_SECONDS + 1e-9].mean(axis=0)
    return (100.0 * (out - r0) / r0).mean(axis=1)


def evaluate(t, out, inflate, deflate, facing: int) -> dict:
    """Event metric and criteria of one listener trace ``out`` (T, 6)."""
    avg = out.mean(axis=1)
    sig = np.column_stack([avg, out])
    ei = event_excess(t, sig, inflate.time_s, inflate.window_end_s)
    ed = event_excess(t, sig, deflate.time_s, deflate.window_end_s)
    inf_avg, def_avg = float(ei.excess[0]), float(ed.excess[0])
    per_inf, per_def = ei.excess[1:], ed.excess[1:]
    face = float(per_inf[facing])
    others = [j for j in range(out.shape[1]) if j != facing]
    frac = {str(j): (float(per_inf[j] / face) if face != 0 else None) for j in others}
    worst = max(others, key=lambda j: per_inf[j])
    pct = percent_of_r0(t, out)
    pi = event_excess(t, pct, inflate.time_s, inflate.window_end_s)
    pd = event_excess(t, pct, deflate.time_s, deflate.window_end_s)
    rec = [j for j in range(out.shape[1]) if j != UNRECORDED_SENSOR]
    pct5 = percent_of_r0(t, out[:, rec])
    p5i = event_excess(t, pct5, inflate.time_s, inflate.window_end_s)
    p5d = event_excess(t, pct5, deflate.time_s, deflate.window_end_s)
    crit = {
        "average_up_during_inflation": bool(inf_avg > SIGN_THRESHOLD),
        "average_down_after_deflation": bool(def_avg < -SIGN_THRESHOLD),
        "facing_sensor_rises": bool(face > SIGN_THRESHOLD),
        "others_flat_or_fall": bool(all(per_inf[j] < OTHERS_FRACTION * face for j in others)),
    }
    return {
        "inflate_excess": inf_avg, "deflate_excess": def_avg,
        "ratio_deflate_over_inflate": def_avg / inf_avg if inf_avg != 0 else None,
        "per_sensor": {"inflate_excess": per_inf.tolist(), "deflate_excess": per_def.tolist()},
        **crit,
        "all_criteria": all(crit.values()),
        "numbers": {
            "average_inflate_excess": inf_avg, "average_deflate_excess": def_avg,
            "facing_sensor": facing, "facing_sensor_inflate_excess": face,
            "others_inflate_excess_over_facing": frac,
            "worst_other_sensor": int(worst),
            "worst_other_over_facing": float(per_inf[worst] / face) if face != 0 else None,
            "others_threshold_fraction": OTHERS_FRACTION, "sign_threshold": SIGN_THRESHOLD,
        },
        "percent_of_R0": {"inflate_excess": float(pi.excess), "deflate_excess": float(pd.excess),
                          "inflate_excess_without_sensor4": float(p5i.excess),
                          "deflate_excess_without_sensor4": float(p5d.excess)},
        "average_at_rest": float(avg[t <= R0_SECONDS + 1e-9].mean()),
        "fit": {"inflate": {"slope": float(ei.slope[0]), "intercept": float(ei.intercept[0])},
                "deflate": {"slope": float(ed.slope[0]), "intercept": float(ed.intercept[0])}},
    }


def run_validation(params, protocol=None, *, A_values=A_VALUES, progress=False) -> dict:
    """Simulate the protocol once and evaluate every sensor variant and the A sweep.

    Returns the ``validation.json`` record plus private arrays under ``_traces``."""
    protocol = protocol or load_protocol("validation7")
    inflate, deflate = _event(protocol, "inflate"), _event(protocol, "deflate")
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)
        net, s0, log = run_protocol(protocol, params, progress=progress)
    n_out = sum(1 for w in caught if "regime" in str(w.message))
    sim_s = time.perf_counter() - t0
    active, facing = active_and_facing(protocol, net)
    L = protocol.listener
    t = log.time
    parts = {(w, c): listener_parts(net, log, params, L, w, c)
             for w in WEIGHTINGS for c in COMPRESSIONS}
    A = params.sensor.A
    default_c = params.sensor.compression
    other_cs = [c for c in COMPRESSIONS if c != default_c]
    traces = {}

    def variants_for(c):
        out = {}
        for w in WEIGHTINGS:
            st, cp = parts[(w, c)]
            traces[(w, c)] = st + A * cp
            out[w] = evaluate(t, traces[(w, c)], inflate, deflate, facing)
            out[w]["compression"] = c
            out[w]["A"] = A
        return out

    variants = variants_for(default_c)
    for oc in other_cs:
        variants[f"compression_{oc}"] = variants_for(oc)
    sweep = {"A": list(A_values)}
    keys = ("inflate_excess", "deflate_excess", "ratio_deflate_over_inflate",
            "average_up_during_inflation", "average_down_after_deflation",
            "facing_sensor_rises", "others_flat_or_fall", "all_criteria")
    for c in (default_c, *other_cs):
        tab = {}
        for w in WEIGHTINGS:
            st, cp = parts[(w, c)]
            ev = [evaluate(t, st + a * cp, inflate, deflate, facing) for a in A_values]
            tab[w] = {k: [e[k] for e in ev] for k in keys}
            tab[w]["facing_sensor_inflate_excess"] = [
                e["numbers"]["facing_sensor_inflate_excess"] for e in ev]
            tab[w]["worst_other_over_facing"] = [e["numbers"]["worst_other_over_facing"]
                                                 for e in ev]
            tab[w]["inflate_excess_percent_of_R0"] = [e["percent_of_R0"]["inflate_excess"]
                                                      for e in ev]
            tab[w]["deflate_excess_percent_of_R0"] = [e["percent_of_R0"]["deflate_excess"]
                                                      for e in ev]
        sweep[c if c == default_c else f"compression_{c}"] = tab
    sweep["default_compression"] = default_c
    dv = variants[params.sensor.weighting]
    ratio_ours = {w: variants[w]["ratio_deflate_over_inflate"] for w in WEIGHTINGS}
    ratio_ours.update({f"compression_{oc}_{w}":
                       variants[f"compression_{oc}"][w]["ratio_deflate_over_inflate"]
                       for oc in other_cs for w in WEIGHTINGS})
    comparison = {
        "ours_default_variant": {
            "weighting": params.sensor.weighting, "compression": default_c, "A": A,
            "inflate_excess": dv["inflate_excess"], "deflate_excess": dv["deflate_excess"],
            "ratio": dv["ratio_deflate_over_inflate"],
            "inflate_excess_percent_of_R0": dv["percent_of_R0"]["inflate_excess"],
            "deflate_excess_percent_of_R0": dv["percent_of_R0"]["deflate_excess"]},
        "ours_ratio_by_variant": ratio_ours,
        "paper_simulator": {**PAPER["simulator"],
                            "ratio": PAPER["simulator"]["deflate"] / PAPER["simulator"]["inflate"]},
        "paper_hardware": {**PAPER["hardware"],
                           "ratio": PAPER["hardware"]["deflate"] / PAPER["hardware"]["inflate"]},
        "note": "ratio = deflate excess / inflate excess of the listener's average; "
                "scale-free, so it compares across units. percent_of_R0 processes our trace "
                "as the hardware was (per-sensor % change from the first 5 s, averaged).",
    }
    tr = traces[(params.sensor.weighting, default_c)]
    record = {
        "protocol": protocol.name, "listener": L, "active_module": active,
        "facing_sensor": facing, "initial_level": float(s0[0]),
        "events": {e.name: {"time_s": e.time_s, "window_end_s": e.window_end_s}
                   for e in protocol.events},
        "thresholds": {"others_fraction": OTHERS_FRACTION, "sign": SIGN_THRESHOLD,
                       "fit_seconds": 2.0},
        "params": {"A": A, "weighting": params.sensor.weighting, "compression": default_c},
        "variants": variants, "A_sweep": sweep, "paper_ratio_comparison": comparison,
        "listener_trace": {"module": L, "variant": f"{params.sensor.weighting}/{default_c}",
                           "time": t.tolist(), "active_level": log.levels[:, active].tolist(),
                           "output": tr.tolist(), "average": tr.mean(axis=1).tolist()},
        "simulation": {"steps": len(t), "dt": params.actuation.dt, "seconds": sim_s,
                       "solve_seconds": log.solve_seconds,
                       "steps_out_of_regime": n_out},
        "_traces": traces, "_levels": log.levels, "_x": log.x, "_network": net,
        "_params": params,
    }
    return record


def public(record: dict) -> dict:
    return {k: v for k, v in record.items() if not k.startswith("_")}


def traces_csv(record: dict) -> str:
    """All variants' listener traces: time_s,weighting,compression,sensor,value (A as run)."""
    t = record["listener_trace"]["time"]
    lines = ["time_s,weighting,compression,sensor,value"]
    for (w, c), out in record["_traces"].items():
        for k, tk in enumerate(t):
            for j in range(out.shape[1]):
                lines.append(f"{tk:.4f},{w},{c},{j},{out[k, j]:.10g}")
    return "\n".join(lines) + "\n"


def plot_fig4b(path, record, weighting=None, compression=None, ax=None):
    """Fig. 4b: the listener's six sensors (facing sensor red), the average thick black,
    the pre-event fits of the average dotted over their windows."""
    from .plotting import _plt
    plt = _plt()
    weighting = weighting or record["params"]["weighting"]
    compression = compression or record["params"]["compression"]
    out = record["_traces"][(weighting, compression)]
    t = np.asarray(record["listener_trace"]["time"])
    key = weighting if compression == record["params"]["compression"] else None
    v = (record["variants"][key] if key else
         record["variants"][f"compression_{compression}"][weighting])
    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(8, 4.5), dpi=130)
    face = record["facing_sensor"]
    others = iter(["C0", "C1", "C2", "C4", "C6", "C8"])     # no red but the facing sensor
    for j in range(out.shape[1]):
        ax.plot(t, out[:, j], color="red" if j == face else next(others),
                lw=1.6 if j == face else 1,
                label=f"sensor {j}" + (" (facing active)" if j == face else ""))
    avg = out.mean(axis=1)
    ax.plot(t, avg, color="k", lw=3, label="average")
    for name in ("inflate", "deflate"):
        e = record["events"][name]
        f = v["fit"][name]
        tt = np.linspace(e["time_s"] - 2.0, e["window_end_s"], 50)
        ax.plot(tt, f["intercept"] + f["slope"] * (tt - e["time_s"]), "k:", lw=1.5)
        ax.axvline(e["time_s"], color="grey", lw=0.8, ls="--")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("sensor output [sim. units]")
    ax.set_title(f"{weighting} / {compression}, A = {record['params']['A']}: inflate "
                 f"{v['inflate_excess']:+.2f}, deflate {v['deflate_excess']:+.2f}", fontsize=9)
    if own:
        ax.legend(ncol=4, fontsize=7, loc="upper left")
        fig.tight_layout()
        fig.savefig(path)
        plt.close(fig)


def plot_variants(path, record):
    from .plotting import _plt
    plt = _plt()
    comps = [record["params"]["compression"]] + [
        c for c in COMPRESSIONS if c != record["params"]["compression"]]
    fig, axes = plt.subplots(len(comps), 3, figsize=(15, 7), dpi=110, sharex=True)
    for i, c in enumerate(comps):
        for k, w in enumerate(WEIGHTINGS):
            plot_fig4b(None, record, w, c, ax=axes[i, k])
    axes[0, 0].legend(ncol=2, fontsize=6, loc="upper left")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_A_sweep(path, record):
    from .plotting import _plt
    plt = _plt()
    sw = record["A_sweep"]
    A = np.array(sw["A"])
    comps = [k for k in sw if k not in ("A", "default_compression")]
    fig, axes = plt.subplots(2, len(comps), figsize=(12, 7), dpi=110, squeeze=False)
    for i, c in enumerate(comps):
        for k, w in enumerate(WEIGHTINGS):
            d = sw[c][w]
            ok = np.array(d["all_criteria"])
            ax = axes[0, i]
            ax.plot(A, d["inflate_excess"], f"C{k}-", label=f"{w} inflate")
            ax.plot(A, d["deflate_excess"], f"C{k}--", label=f"{w} deflate")
            ax.plot(A[ok], np.array(d["inflate_excess"])[ok], f"C{k}o", ms=4)
            ax2 = axes[1, i]
            r = np.array([np.nan if v is None else v for v in d["worst_other_over_facing"]])
            ax2.plot(A, r, f"C{k}-", label=w)
        axes[0, i].axhline(0, color="k", lw=0.5)
        axes[0, i].axvline(PAPER_A, color="grey", ls=":")
        cname = c.split("_", 1)[1] if c.startswith("compression_") else c
        axes[0, i].set_title(f"compression: {cname} (dots: all four criteria true)", fontsize=9)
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


def summary_lines(record) -> list[str]:
    lines = ["| variant | inflate excess | deflate excess | ratio | avg up | avg down | "
             "facing rises | others flat/fall (worst other/facing) |", "|---|---|---|---|---|---|---|---|"]
    items = [(f"{w}/{record['params']['compression']}", record["variants"][w]) for w in WEIGHTINGS]
    oc = [k for k in record["variants"] if k.startswith("compression_")][0]
    items += [(f"{w}/{oc.split('_', 1)[1]}", record["variants"][oc][w]) for w in WEIGHTINGS]
    for name, v in items:
        r = v["ratio_deflate_over_inflate"]
        wr = v["numbers"]["worst_other_over_facing"]
        lines.append(f"| {name} | {v['inflate_excess']:+.3f} | {v['deflate_excess']:+.3f} | "
                     f"{r:+.3f} | {v['average_up_during_inflation']} | "
                     f"{v['average_down_after_deflation']} | {v['facing_sensor_rises']} "
                     f"({v['numbers']['facing_sensor_inflate_excess']:+.3f}) | "
                     f"{v['others_flat_or_fall']} ({wr:+.2f}) |")
    return lines


RENDER_TIME_S = 45.0   # the cluster render (cf. Fig. 1b): active module fully inflated


def write_outputs(tmp, record, *, render=True) -> list[str]:
    """Write validation.json, the CSV and figures (and, with ``render``, a pyvista render of
    the cluster at RENDER_TIME_S, cf. Fig. 1b) into ``tmp``; returns the figure names."""
    from .io import to_json
    (tmp / "validation.json").write_text(to_json(public(record)))
    (tmp / "listener_traces.csv").write_text(traces_csv(record))
    plot_fig4b(tmp / "fig4b_listener.png", record)
    plot_variants(tmp / "validation_variants.png", record)
    plot_A_sweep(tmp / "validation_A_sweep.png", record)
    figs = ["fig4b_listener.png", "validation_variants.png", "validation_A_sweep.png"]
    if render:
        from .render import render_sheet
        t = np.asarray(record["listener_trace"]["time"])
        k = int(np.argmin(np.abs(t - RENDER_TIME_S)))
        net, x, lv = record["_network"], record["_x"][k], record["_levels"][k]
        params = record["_params"]
        out = sensor_readings(x, net, lv, params).output
        render_sheet(tmp / "render_cluster.png", x, net, out, window_size=(900, 800),
                     title=f"t = {t[k]:.1f} s: module {record['active_module']} inflated "
                           f"(level {lv[record['active_module']]:.2f})")
        figs.append("render_cluster.png")
    return figs


def add_parser(subparsers):
    p = subparsers.add_parser(
        "validate", help="the paper's 7-module validation sequence (Fig. 4b) and criteria",
        description="Simulate the validation protocol, evaluate the event metric for every "
                    "sensor variant and an A sweep; writes validation.json, "
                    "listener_traces.csv and figures into --out.")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--params", default=None, help="parameter TOML (default: built-in)")
    p.add_argument("--no-render", action="store_true", help="skip the pyvista render")
    p.add_argument("--protocol", default="validation7",
                   help="validation7 (built in) or a protocol TOML file (see docs/experiments.md)")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from .io import staged_dir
    from .params import load_params
    params = load_params(args.params)
    protocol = load_protocol(args.protocol)
    rec = run_validation(params, protocol, progress=True)
    with staged_dir(args.out) as tmp:
        write_outputs(tmp, rec, render=not getattr(args, "no_render", False))
    print("\n".join(summary_lines(rec)))
    c = rec["paper_ratio_comparison"]
    print(f"validate: ratio deflate/inflate ours {c['ours_default_variant']['ratio']:+.3f}, "
          f"paper simulator {c['paper_simulator']['ratio']:+.3f}, hardware "
          f"{c['paper_hardware']['ratio']:+.3f} -> {args.out}/validation.json", file=sys.stderr)
    return 0
