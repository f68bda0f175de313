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

import time
import warnings
from dataclasses import dataclass

import numpy as np

from spring_model.errors import InputError
from spring_model.events import event_excess
from spring_model.listener import active_and_facing, listener_parts
from spring_model.params import COMPRESSIONS, WEIGHTINGS
from spring_model.network import Network
from spring_model.params import Params
from spring_model.protocol import load_protocol, run_protocol
from spring_model.records import to_json

OTHERS_FRACTION = 0.10       # "flat or falling": inflation excess < 10 % of the facing sensor's
SIGN_THRESHOLD = 0.0         # "up" means excess > 0, "down" excess < 0 (simulator units)
A_VALUES = tuple(round(0.1 * k, 10) for k in range(31))   # 0, 0.1, ..., 3.0
PAPER_A = 1.3
R0_SECONDS = 5.0             # hardware normalisation: R0 = mean of the first 5 s (Fig. 4a)
UNRECORDED_SENSOR = 4        # the paper's sensor 5 (ours 4) was not recorded on hardware
PAPER = {"simulator": {"inflate": 12.7, "deflate": -33.0, "unit": "simulator units"},
         "hardware": {"inflate": 18.0, "deflate": -8.0, "unit": "% of R0"}}


def protocol_event(protocol, name):
    """The protocol's event called ``name`` (InputError if it has none)."""
    for e in protocol.events:
        if e.name == name:
            return e
    raise InputError(f"protocol {protocol.name}: no event named {name!r}; validate needs "
                     "'inflate' and 'deflate' events")


def check_validation_protocol(protocol):
    """The (inflate, deflate) events a validation protocol needs (InputError without)."""
    return protocol_event(protocol, "inflate"), protocol_event(protocol, "deflate")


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
    rest, end = t <= R0_SECONDS + 1e-9, t >= t[-1] - R0_SECONDS - 1e-9
    face_def = float(per_def[facing])
    face_end = float(out[end, facing].mean() - out[rest, facing].mean())
    return {
        "inflate_excess": inf_avg, "deflate_excess": def_avg,
        "ratio_deflate_over_inflate": def_avg / inf_avg if inf_avg != 0 else None,
        "per_sensor": {"inflate_excess": per_inf.tolist(), "deflate_excess": per_def.tolist()},
        **crit,
        "all_criteria": all(crit.values()),
        # Statement (a) of the paper's simulator (Sec. IV-C): the facing sensor falls
        # after the deflation event and ends below rest (last 5 s vs first 5 s).
        "facing_sensor_falls_after_deflation": bool(face_def < -SIGN_THRESHOLD),
        "facing_sensor_ends_below_rest": bool(face_end < -SIGN_THRESHOLD),
        "facing_sensor_up_then_down": bool(face > SIGN_THRESHOLD and face_def < -SIGN_THRESHOLD
                                           and face_end < -SIGN_THRESHOLD),
        "numbers": {
            "average_inflate_excess": inf_avg, "average_deflate_excess": def_avg,
            "facing_sensor": facing, "facing_sensor_inflate_excess": face,
            "others_inflate_excess_over_facing": frac,
            "worst_other_sensor": int(worst),
            "worst_other_over_facing": float(per_inf[worst] / face) if face != 0 else None,
            "others_threshold_fraction": OTHERS_FRACTION, "sign_threshold": SIGN_THRESHOLD,
            "facing_sensor_deflate_excess": face_def,
            "facing_sensor_end_minus_rest": face_end,
        },
        "percent_of_R0": {"inflate_excess": float(pi.excess), "deflate_excess": float(pd.excess),
                          "inflate_excess_without_sensor4": float(p5i.excess),
                          "deflate_excess_without_sensor4": float(p5d.excess)},
        "average_at_rest": float(avg[t <= R0_SECONDS + 1e-9].mean()),
        "fit": {"inflate": {"slope": float(ei.slope[0]), "intercept": float(ei.intercept[0])},
                "deflate": {"slope": float(ed.slope[0]), "intercept": float(ed.intercept[0])}},
    }


@dataclass(frozen=True)
class ValidationResult:
    """The validation experiment: ``record`` is the content of validation.json; the arrays
    behind the figures beside it. traces: {(weighting, compression): (T, 6) listener
    outputs at A as run}; levels (T, M); x (T, N, 2) [mm]; network and params as run."""
    record: dict
    traces: dict
    levels: np.ndarray
    x: np.ndarray
    network: Network
    params: Params

    def to_json(self) -> str:
        return to_json(self.record)


def run_validation(params, protocol=None, *, A_values=A_VALUES,
                   progress=None) -> ValidationResult:
    """Simulate the protocol once and evaluate every sensor variant and the A sweep.

    progress : optional callback ``progress(stage, done, total, note)`` (time steps)."""
    protocol = protocol or load_protocol("validation7")
    inflate, deflate = check_validation_protocol(protocol)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)   # counted from in_regime below
        net, s0, log = run_protocol(protocol, params, progress=progress)
    n_out = int((~log.in_regime).sum())
    sim_s = time.perf_counter() - t0
    active, facing = active_and_facing(protocol, net)
    L = protocol.listener
    t = log.time
    st_all, cp_all = listener_parts(net, log, params, L)
    parts = {(w, c): (st_all[w], cp_all[c]) for w in WEIGHTINGS for c in COMPRESSIONS}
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
    }
    return ValidationResult(record=record, traces=traces, levels=log.levels, x=log.x,
                            network=net, params=params)
