"""Measured sensor logs: read, validate and normalise as the paper does (Sec. IV-C, Fig. 4a).

A log is a CSV with the header ``trial,time_s,module,sensor,resistance``: one row per sample
of one sensor (resistance in ohms or any positive unit; only ratios are used). A sensor that
was not recorded has no rows (the paper's sensor 5 is our sensor 4). Every trial must record
the same channels (module, sensor), and there must be at least 2 trials (the diagnosis scores
on withheld trials).

Normalisation (the paper's): per trial and channel, R0 = mean resistance over the samples with
t <= ``R0_SECONDS`` = 5 s; signal = 100 (R - R0) / R0, in % of R0.

Bad input is refused with one ``InputError`` line naming the file, the kind of problem, the
first few offending lines (line 1 is the header) and how many there are.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spring_model.errors import InputError
from spring_model.textfile import read_text

HEADER = ("trial", "time_s", "module", "sensor", "resistance")
R0_SECONDS = 5.0          # [s] the paper's normalisation window, samples with t <= 5 s
MIN_TRIALS = 2
# Largest log file read: parsing takes ~23x the file size in memory (measured: a 50 MB log,
# 1.15 GB peak RSS), so 128 MiB stays within ~3 GB; larger logs are refused up front.
MAX_LOG_BYTES = 128 * 2 ** 20
MIN_R0_SAMPLES = 2
N_SENSORS = 6
_SHOW = 5                 # offending lines listed in an error message


@dataclass(frozen=True)
class Channel:
    """One recorded sensor in one trial. time : (T,) [s] increasing; value : (T,)."""
    trial: int
    module: int
    sensor: int
    time: np.ndarray
    value: np.ndarray


@dataclass(frozen=True)
class SensorLogs:
    """Measured logs. trials : sorted trial ids; channels : sorted (module, sensor) pairs,
    the same in every trial; data[(trial, module, sensor)] -> Channel; unit : 'ohm' for
    raw resistance, '% of R0' once normalised."""
    trials: tuple
    channels: tuple
    data: dict
    unit: str
    source: str = "logs"

    def channel(self, trial, module, sensor) -> Channel:
        return self.data[(trial, module, sensor)]


def _fail(source, what, bad, expected):
    lines = ", ".join(f"line {n} ({txt})" for n, txt in bad[:_SHOW])
    more = f" and {len(bad) - _SHOW} more" if len(bad) > _SHOW else ""
    raise InputError(f"{source}: {len(bad)} row(s) with {what}: {lines}{more}; expected "
                     f"{expected}")


def parse_logs(text: str, n_modules: int, source: str = "logs") -> SensorLogs:
    """Validate CSV text (see the module docstring). n_modules: modules of the layout."""
    rows = list(csv.reader(text.splitlines()))
    if not rows:
        raise InputError(f"{source}: empty file; expected the header {','.join(HEADER)}")
    header = tuple(h.strip() for h in rows[0])
    if header != HEADER:
        raise InputError(f"{source}: header {','.join(header)!r}; expected "
                         f"{','.join(HEADER)!r}")
    recs, bad_fields, bad_num, bad_finite, bad_r, bad_id = [], [], [], [], [], []
    for n, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        txt = ",".join(row)
        if len(row) != 5:
            bad_fields.append((n, txt))
            continue
        try:
            tr, mo, se = (int(row[0]), int(row[2]), int(row[3]))
            t, r = float(row[1]), float(row[4])
        except ValueError:
            bad_num.append((n, txt))
            continue
        if not (math.isfinite(t) and math.isfinite(r)):
            bad_finite.append((n, txt))
            continue
        if r <= 0:
            bad_r.append((n, txt))
            continue
        if not (0 <= mo < n_modules and 0 <= se < N_SENSORS):
            bad_id.append((n, txt))
            continue
        recs.append((n, tr, mo, se, t, r))
    if bad_fields:
        _fail(source, "the wrong number of fields", bad_fields, "5 fields")
    if bad_num:
        _fail(source, "non-numeric values", bad_num,
              "integer trial, module, sensor and numeric time_s, resistance")
    if bad_finite:
        _fail(source, "non-finite values", bad_finite, "finite time_s and resistance")
    if bad_r:
        _fail(source, "non-positive resistance", bad_r, "resistance > 0")
    if bad_id:
        _fail(source, "an unknown module or sensor", bad_id,
              f"module 0..{n_modules - 1} and sensor 0..{N_SENSORS - 1}")
    if not recs:
        raise InputError(f"{source}: no data rows; expected at least {MIN_TRIALS} trials")
    groups: dict = {}
    for rec in recs:
        groups.setdefault(rec[1:4], []).append(rec)
    bad_order, bad_dup = [], []
    for g in groups.values():
        for a, b in zip(g, g[1:]):
            if b[4] == a[4]:
                bad_dup.append((b[0], f"t = {b[4]!r} s again, as on line {a[0]}"))
            elif b[4] < a[4]:
                bad_order.append((b[0], f"t = {b[4]!r} s after {a[4]!r} s on line {a[0]}"))
    if bad_dup:
        _fail(source, "a duplicate time within a trial and sensor", bad_dup, "one sample per time")
    if bad_order:
        _fail(source, "unsorted times within a trial and sensor", bad_order,
              "increasing time_s within each trial and sensor")
    trials = tuple(sorted({k[0] for k in groups}))
    if len(trials) < MIN_TRIALS:
        raise InputError(f"{source}: {len(trials)} trial(s) ({', '.join(map(str, trials))}); "
                         f"expected at least {MIN_TRIALS}")
    per_trial = {tr: {(k[1], k[2]) for k in groups if k[0] == tr} for tr in trials}
    channels = tuple(sorted(set().union(*per_trial.values())))
    for tr in trials:
        missing = sorted(set(channels) - per_trial[tr])
        if missing:
            m, s = missing[0]
            raise InputError(f"{source}: trial {tr} has no rows for module {m} sensor {s} "
                             f"({len(missing)} channel(s) missing); expected every trial to "
                             "record the same sensors")
    data = {}
    for k, g in groups.items():
        t = np.array([r[4] for r in g])
        v = np.array([r[5] for r in g])
        n0 = int((t <= R0_SECONDS + 1e-9).sum())
        if n0 < MIN_R0_SAMPLES:
            raise InputError(f"{source}: trial {k[0]} module {k[1]} sensor {k[2]}: {n0} "
                             f"sample(s) with t <= {R0_SECONDS} s (line {g[0][0]}); expected "
                             f"at least {MIN_R0_SAMPLES} for R0")
        data[k] = Channel(*k, time=t, value=v)
    return SensorLogs(trials=trials, channels=channels, data=data, unit="ohm", source=source)


def read_logs(path: str | Path, n_modules: int) -> SensorLogs:
    """Read and validate a log CSV file (see the module docstring)."""
    p = Path(path)
    text = read_text(p, "log file", max_bytes=MAX_LOG_BYTES)
    return parse_logs(text, n_modules, source=str(p))


def normalise(logs: SensorLogs) -> SensorLogs:
    """signal = 100 (R - R0) / R0 with R0 the mean over t <= 5 s of each trial and channel."""
    if logs.unit != "ohm":
        raise InputError(f"{logs.source}: already normalised ({logs.unit})")
    out = {}
    for k, c in logs.data.items():
        r0 = c.value[c.time <= R0_SECONDS + 1e-9].mean()
        out[k] = Channel(c.trial, c.module, c.sensor, c.time, 100.0 * (c.value - r0) / r0)
    return SensorLogs(logs.trials, logs.channels, out, unit="% of R0", source=logs.source)


def logs_csv_text(trials: dict, times, channels, resistance: dict) -> str:
    """CSV text in the log format. resistance[trial] : (T, C) ohms for ``channels``; times :
    (T,) [s], or {trial: (T_k,)} for a clock of each trial's own."""
    lines = [",".join(HEADER)]
    for tr in trials:
        R = resistance[tr]
        for i, t in enumerate(times[tr] if isinstance(times, dict) else times):
            for c, (m, s) in enumerate(channels):
                lines.append(f"{tr},{t:.4f},{m},{s},{R[i, c]:.10g}")
    return "\n".join(lines) + "\n"
