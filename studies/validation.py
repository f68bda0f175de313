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
from dataclasses import dataclass, fields

import numpy as np

from spring_model.errors import InputError
from spring_model.events import event_excess
from spring_model.listener import active_and_facing, listener_parts
from spring_model.params import COMPRESSIONS, WEIGHTINGS
from spring_model.network import Network
from spring_model.params import Params
from spring_model.protocol import load_protocol, run_protocol
from spring_model.records import Record, to_json

OTHERS_FRACTION = 0.10       # "flat or falling": inflation excess < 10 % of the facing sensor's
SIGN_THRESHOLD = 0.0         # "up" means excess > 0, "down" excess < 0 (simulator units)
A_VALUES = tuple(round(0.1 * k, 10) for k in range(31))   # 0, 0.1, ..., 3.0
PAPER_A = 1.3
R0_SECONDS = 5.0             # hardware normalisation: R0 = mean of the first 5 s (Fig. 4a)
UNRECORDED_SENSOR = 4        # the paper's sensor 5 (ours 4) was not recorded on hardware
PAPER = {"simulator": {"inflate": 12.7, "deflate": -33.0, "unit": "simulator units"},
         "hardware": {"inflate": 18.0, "deflate": -8.0, "unit": "% of R0"}}


@dataclass(frozen=True)
class PerSensor(Record):
    """Per-sensor event excesses (listener sensors 0..K-1)."""
    inflate_excess: list
    deflate_excess: list


@dataclass(frozen=True)
class EventNumbers(Record):
    """The raw numbers behind the criteria."""
    average_inflate_excess: float
    average_deflate_excess: float
    facing_sensor: int
    facing_sensor_inflate_excess: float
    others_inflate_excess_over_facing: dict    # {str(sensor): ratio or None}
    worst_other_sensor: int
    worst_other_over_facing: float | None
    others_threshold_fraction: float
    sign_threshold: float
    facing_sensor_deflate_excess: float
    facing_sensor_end_minus_rest: float


@dataclass(frozen=True)
class PercentOfR0(Record):
    """Event excesses of the trace processed as the hardware (% of R0)."""
    inflate_excess: float
    deflate_excess: float
    inflate_excess_without_sensor4: float
    deflate_excess_without_sensor4: float


@dataclass(frozen=True)
class Line(Record):
    slope: float
    intercept: float


@dataclass(frozen=True)
class EventFits(Record):
    """The pre-event line fits of the listener average."""
    inflate: Line
    deflate: Line


@dataclass(frozen=True)
class Evaluation(Record):
    """Event metric and criteria of one listener trace (``evaluate``)."""
    inflate_excess: float
    deflate_excess: float
    ratio_deflate_over_inflate: float | None
    per_sensor: PerSensor
    average_up_during_inflation: bool
    average_down_after_deflation: bool
    facing_sensor_rises: bool
    others_flat_or_fall: bool
    all_criteria: bool
    facing_sensor_falls_after_deflation: bool
    facing_sensor_ends_below_rest: bool
    facing_sensor_up_then_down: bool
    numbers: EventNumbers
    percent_of_R0: PercentOfR0
    average_at_rest: float
    fit: EventFits


@dataclass(frozen=True)
class Variant(Evaluation):
    """An ``Evaluation`` of one sensor variant with its compression and A."""
    compression: str
    A: float


@dataclass(frozen=True)
class Variants(Record):
    """The sensor variants: ``by_weighting`` {weighting: Variant} at the default compression,
    ``other_compressions`` {compression: {weighting: Variant}}. JSON keys: the weightings,
    then ``compression_<name>`` per other compression."""
    by_weighting: dict
    other_compressions: dict

    def get(self, weighting, compression) -> Variant:
        v = self.by_weighting[weighting]
        if compression == v.compression:
            return v
        return self.other_compressions[compression][weighting]

    def to_dict(self) -> dict:
        d = {w: v.to_dict() for w, v in self.by_weighting.items()}
        for c, tab in self.other_compressions.items():
            d[f"compression_{c}"] = {w: v.to_dict() for w, v in tab.items()}
        return d


@dataclass(frozen=True)
class SweepTable(Record):
    """One variant's A sweep: a list over A per quantity."""
    inflate_excess: list
    deflate_excess: list
    ratio_deflate_over_inflate: list
    average_up_during_inflation: list
    average_down_after_deflation: list
    facing_sensor_rises: list
    others_flat_or_fall: list
    all_criteria: list
    facing_sensor_inflate_excess: list
    worst_other_over_facing: list
    inflate_excess_percent_of_R0: list
    deflate_excess_percent_of_R0: list


@dataclass(frozen=True)
class ASweep(Record):
    """tables: {compression: {weighting: SweepTable}}, the default compression first. JSON
    keys: ``A``, the default compression, ``compression_<name>`` per other one, then
    ``default_compression``."""
    A: list
    tables: dict
    default_compression: str

    def to_dict(self) -> dict:
        d = {"A": list(self.A)}
        for c, tab in self.tables.items():
            key = c if c == self.default_compression else f"compression_{c}"
            d[key] = {w: t.to_dict() for w, t in tab.items()}
        d["default_compression"] = self.default_compression
        return d


@dataclass(frozen=True)
class DefaultVariant(Record):
    weighting: str
    compression: str
    A: float
    inflate_excess: float
    deflate_excess: float
    ratio: float | None
    inflate_excess_percent_of_R0: float
    deflate_excess_percent_of_R0: float


@dataclass(frozen=True)
class PaperNumbers(Record):
    inflate: float
    deflate: float
    unit: str
    ratio: float


@dataclass(frozen=True)
class RatioComparison(Record):
    """Our deflate / inflate ratio beside the paper's. ours_ratio_by_variant: {variant: ratio}."""
    ours_default_variant: DefaultVariant
    ours_ratio_by_variant: dict
    paper_simulator: PaperNumbers
    paper_hardware: PaperNumbers
    note: str


@dataclass(frozen=True)
class EventWindow(Record):
    time_s: float
    window_end_s: float


@dataclass(frozen=True)
class Thresholds(Record):
    others_fraction: float
    sign: float
    fit_seconds: float


@dataclass(frozen=True)
class SensorChoice(Record):
    A: float
    weighting: str
    compression: str


@dataclass(frozen=True)
class ListenerTrace(Record):
    module: int
    variant: str
    time: list
    active_level: list
    output: list
    average: list


@dataclass(frozen=True)
class Simulation(Record):
    steps: int
    dt: float
    seconds: float
    solve_seconds: float
    steps_out_of_regime: int


@dataclass(frozen=True)
class ValidationRecord(Record):
    """The content of validation.json. events: {event name: EventWindow}."""
    protocol: str
    listener: int
    active_module: int
    facing_sensor: int
    initial_level: float
    events: dict
    thresholds: Thresholds
    params: SensorChoice
    variants: Variants
    A_sweep: ASweep
    paper_ratio_comparison: RatioComparison
    listener_trace: ListenerTrace
    simulation: Simulation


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


def evaluate(t, out, inflate, deflate, facing: int) -> Evaluation:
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
    return Evaluation(
        inflate_excess=inf_avg, deflate_excess=def_avg,
        ratio_deflate_over_inflate=def_avg / inf_avg if inf_avg != 0 else None,
        per_sensor=PerSensor(inflate_excess=per_inf.tolist(), deflate_excess=per_def.tolist()),
        **crit,
        all_criteria=all(crit.values()),
        # Statement (a) of the paper's simulator (Sec. IV-C): the facing sensor falls
        # after the deflation event and ends below rest (last 5 s vs first 5 s).
        facing_sensor_falls_after_deflation=bool(face_def < -SIGN_THRESHOLD),
        facing_sensor_ends_below_rest=bool(face_end < -SIGN_THRESHOLD),
        facing_sensor_up_then_down=bool(face > SIGN_THRESHOLD and face_def < -SIGN_THRESHOLD
                                        and face_end < -SIGN_THRESHOLD),
        numbers=EventNumbers(
            average_inflate_excess=inf_avg, average_deflate_excess=def_avg,
            facing_sensor=facing, facing_sensor_inflate_excess=face,
            others_inflate_excess_over_facing=frac,
            worst_other_sensor=int(worst),
            worst_other_over_facing=float(per_inf[worst] / face) if face != 0 else None,
            others_threshold_fraction=OTHERS_FRACTION, sign_threshold=SIGN_THRESHOLD,
            facing_sensor_deflate_excess=face_def,
            facing_sensor_end_minus_rest=face_end),
        percent_of_R0=PercentOfR0(inflate_excess=float(pi.excess),
                                  deflate_excess=float(pd.excess),
                                  inflate_excess_without_sensor4=float(p5i.excess),
                                  deflate_excess_without_sensor4=float(p5d.excess)),
        average_at_rest=float(avg[t <= R0_SECONDS + 1e-9].mean()),
        fit=EventFits(inflate=Line(slope=float(ei.slope[0]), intercept=float(ei.intercept[0])),
                      deflate=Line(slope=float(ed.slope[0]), intercept=float(ed.intercept[0]))),
    )


@dataclass(frozen=True)
class ValidationResult:
    """The validation experiment: ``record`` (a ``ValidationRecord``) is the content of
    validation.json; the arrays behind the figures beside it. traces: {(weighting, compression): (T, 6) listener
    outputs at A as run}; levels (T, M); x (T, N, 2) [mm]; network and params as run."""
    record: ValidationRecord
    traces: dict
    levels: np.ndarray
    x: np.ndarray
    network: Network
    params: Params

    def to_json(self) -> str:
        return to_json(self.record.to_dict())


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
            e = evaluate(t, traces[(w, c)], inflate, deflate, facing)
            out[w] = Variant(**{f.name: getattr(e, f.name) for f in fields(e)},
                             compression=c, A=A)
        return out

    variants = Variants(by_weighting=variants_for(default_c),
                        other_compressions={oc: variants_for(oc) for oc in other_cs})
    keys = ("inflate_excess", "deflate_excess", "ratio_deflate_over_inflate",
            "average_up_during_inflation", "average_down_after_deflation",
            "facing_sensor_rises", "others_flat_or_fall", "all_criteria")
    tables = {}
    for c in (default_c, *other_cs):
        tab = {}
        for w in WEIGHTINGS:
            st, cp = parts[(w, c)]
            ev = [evaluate(t, st + a * cp, inflate, deflate, facing) for a in A_values]
            tab[w] = SweepTable(
                **{k: [getattr(e, k) for e in ev] for k in keys},
                facing_sensor_inflate_excess=[e.numbers.facing_sensor_inflate_excess
                                              for e in ev],
                worst_other_over_facing=[e.numbers.worst_other_over_facing for e in ev],
                inflate_excess_percent_of_R0=[e.percent_of_R0.inflate_excess for e in ev],
                deflate_excess_percent_of_R0=[e.percent_of_R0.deflate_excess for e in ev])
        tables[c] = tab
    sweep = ASweep(A=list(A_values), tables=tables, default_compression=default_c)
    dv = variants.by_weighting[params.sensor.weighting]
    ratio_ours = {w: variants.by_weighting[w].ratio_deflate_over_inflate for w in WEIGHTINGS}
    ratio_ours.update({f"compression_{oc}_{w}":
                       variants.other_compressions[oc][w].ratio_deflate_over_inflate
                       for oc in other_cs for w in WEIGHTINGS})
    comparison = RatioComparison(
        ours_default_variant=DefaultVariant(
            weighting=params.sensor.weighting, compression=default_c, A=A,
            inflate_excess=dv.inflate_excess, deflate_excess=dv.deflate_excess,
            ratio=dv.ratio_deflate_over_inflate,
            inflate_excess_percent_of_R0=dv.percent_of_R0.inflate_excess,
            deflate_excess_percent_of_R0=dv.percent_of_R0.deflate_excess),
        ours_ratio_by_variant=ratio_ours,
        paper_simulator=PaperNumbers(**PAPER["simulator"], ratio=PAPER["simulator"]["deflate"]
                                     / PAPER["simulator"]["inflate"]),
        paper_hardware=PaperNumbers(**PAPER["hardware"], ratio=PAPER["hardware"]["deflate"]
                                    / PAPER["hardware"]["inflate"]),
        note="ratio = deflate excess / inflate excess of the listener's average; "
             "scale-free, so it compares across units. percent_of_R0 processes our trace "
             "as the hardware was (per-sensor % change from the first 5 s, averaged).",
    )
    tr = traces[(params.sensor.weighting, default_c)]
    record = ValidationRecord(
        protocol=protocol.name, listener=L, active_module=active,
        facing_sensor=facing, initial_level=float(s0[0]),
        events={e.name: EventWindow(time_s=e.time_s, window_end_s=e.window_end_s)
                for e in protocol.events},
        thresholds=Thresholds(others_fraction=OTHERS_FRACTION, sign=SIGN_THRESHOLD,
                              fit_seconds=2.0),
        params=SensorChoice(A=A, weighting=params.sensor.weighting, compression=default_c),
        variants=variants, A_sweep=sweep, paper_ratio_comparison=comparison,
        listener_trace=ListenerTrace(module=L, variant=f"{params.sensor.weighting}/{default_c}",
                                     time=t.tolist(), active_level=log.levels[:, active].tolist(),
                                     output=tr.tolist(), average=tr.mean(axis=1).tolist()),
        simulation=Simulation(steps=len(t), dt=params.actuation.dt, seconds=sim_s,
                              solve_seconds=log.solve_seconds, steps_out_of_regime=n_out),
    )
    return ValidationResult(record=record, traces=traces, levels=log.levels, x=log.x,
                            network=net, params=params)
