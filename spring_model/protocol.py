"""Experiment protocols: a layout, a sleeve, initial levels and timed level commands.

The built-in protocol ``validation7`` is the paper's validation sequence (Sec. IV-C, Fig. 4):
seven modules in the hexagonal cluster inside the compliant sleeve, all initialised with
3.5 s of inflation (level 0.5 at the default rates); module 1 (the active boundary module)
inflates to level 1 from t = 34 s, holds, and deflates to level 0 from t = 48 s; the run
lasts to t = 70 s; module 0 (the centre) listens. Two more on the same cluster, for
diagnosis experiments: ``rotate7`` (each ring module driven in turn 0.5 -> 1 -> 0 -> 0.5)
and ``revisit7`` (module 1 reaching level 0.5 from above and from below).

A protocol file is TOML (every time in s, every level in [0, 1]):

    name = "validation7"
    layout = "hex7"            # hex7 | sheet:CxR | single | CSV of centres (x,y[,row]),
                               # a relative path is read from the protocol file's folder
    # centres = [[0.0, 0.0], [1.0, 0.0]]   # or inline centres in lattice units instead
    sleeve = true              # optional, default false
    initial_inflation_s = 3.5  # either this (levels from the inflation rate) ...
    # initial_levels = 0.5     # ... or a level, a list of one level per module, or "bent"
    duration_s = 70.0
    listener = 0               # optional, default 0: the module whose sensors are analysed

    [[command]]                # a level command: from time_s, module moves to target_level
    time_s = 34.0              # at the inflation / deflation rate; module = -1 means all
    module = 1
    target_level = 1.0

    [[event]]                  # optional: events for the metric in ``events.py``
    name = "inflate"
    time_s = 34.0
    window_end_s = 48.0

``protocol_to_toml`` writes this format back, so ``load_protocol(save(p)) == p``. Any other
key, a missing required key, a level outside [0, 1], a module id outside the layout, a
negative time or an event window that does not end after its event is refused with one
``InputError`` line naming the key and the value.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .actuation import Schedule, make_schedule
from .errors import InputError
from .layout import Layout, bent_levels, check_levels, from_centres, parse_layout

_TOP_KEYS = {"name", "layout", "centres", "rows", "sleeve", "initial_inflation_s",
             "initial_levels", "duration_s", "listener", "command", "event"}
_COMMAND_KEYS = ("time_s", "module", "target_level")
_EVENT_KEYS = ("name", "time_s", "window_end_s")


@dataclass(frozen=True)
class Event:
    """An event for the pre-event-fit metric: at ``time_s``, window (time_s, window_end_s]."""
    name: str
    time_s: float
    window_end_s: float


@dataclass(frozen=True)
class Protocol:
    """An experiment. Exactly one of ``layout`` (a spec string) or ``centres`` is set.

    layout : str | None, ``hex7`` | ``sheet:CxR`` | ``single`` | path of a layout CSV
    centres : tuple of (x, y) in lattice units | None; rows : tuple of int | None
    initial_inflation_s : float | None [s]; initial_levels : float | "bent" | tuple | None
    commands : tuple of (time_s, module, target_level); module -1 = all
    events : tuple of Event
    """
    name: str
    layout: str | None
    sleeve: bool
    duration_s: float
    commands: tuple
    initial_inflation_s: float | None = None
    initial_levels: object = None
    listener: int = 0
    events: tuple = ()
    centres: tuple | None = None
    rows: tuple | None = None
    base_dir: str = field(default=".", compare=False)

    def build_layout(self) -> Layout:
        if self.centres is not None:
            return from_centres(self.name, self.centres, self.rows)
        spec = self.layout
        if spec not in ("single", "hex7") and not spec.startswith("sheet:"):
            p = Path(spec)
            spec = str(p if p.is_absolute() else Path(self.base_dir) / p)
        return parse_layout(spec)

    def levels(self, layout: Layout, params) -> np.ndarray:
        """Initial levels (M,): from the inflation time at the inflation rate, or as given."""
        m = layout.n_modules
        if self.initial_inflation_s is not None:
            mp = params.module
            s = min(1.0, self.initial_inflation_s * mp.inflation_rate / (mp.r_max - mp.r_min))
            return np.full(m, s)
        v = self.initial_levels
        if isinstance(v, str):
            return bent_levels(layout)
        if isinstance(v, (int, float)):
            return check_levels(np.full(m, float(v)), m)
        return check_levels(np.array(v, dtype=float), m)

    def schedule(self, n_modules: int) -> Schedule:
        return make_schedule(self.commands, n_modules)


def validation7() -> Protocol:
    """The paper's validation sequence (Sec. IV-C, Fig. 4b)."""
    return Protocol(
        name="validation7", layout="hex7", sleeve=True, duration_s=70.0,
        initial_inflation_s=3.5, listener=0,
        commands=((34.0, 1, 1.0), (48.0, 1, 0.0)),
        events=(Event("inflate", 34.0, 48.0), Event("deflate", 48.0, 62.0)))


ROTATE_FIRST_S = 34.0   # [s] the first ring module's command (as validation7's)
ROTATE_SLOT_S = 24.0    # [s] per ring module: up to 1 at 0, down to 0 at 8, back to 0.5 at 16


def rotate7() -> Protocol:
    """validation7's cluster with each ring module 1..6 driven in turn 0.5 -> 1 -> 0 -> 0.5
    (a 24 s slot each: up at its start, down 8 s later, back to 0.5 after 16 s; the ramps
    take 3.5 / 7 / 3.5 s at the default rates), so that every listener sensor faces an active
    module once; the centre listens."""
    cmds, events = [], []
    for k in range(1, 7):
        t0 = ROTATE_FIRST_S + (k - 1) * ROTATE_SLOT_S
        cmds += [(t0, k, 1.0), (t0 + 8.0, k, 0.0), (t0 + 16.0, k, 0.5)]
        events += [Event(f"inflate_{k}", t0, t0 + 8.0), Event(f"deflate_{k}", t0 + 8.0,
                                                              t0 + 16.0)]
    return Protocol(
        name="rotate7", layout="hex7", sleeve=True,
        duration_s=ROTATE_FIRST_S + 6 * ROTATE_SLOT_S, initial_inflation_s=3.5, listener=0,
        commands=tuple(cmds), events=tuple(events))


def revisit7() -> Protocol:
    """validation7's cluster with module 1 revisiting level 0.5 by different paths: up to
    1 at 34 s, down to 0.5 at 44 s (from above), to 0 at 54 s, up to 0.5 at 64 s (from
    below), up to 1 at 74 s, down to 0.5 at 84 s (from above); a rate-independent memory
    (hysteresis) shows as different outputs at the same level."""
    cmds = ((34.0, 1, 1.0), (44.0, 1, 0.5), (54.0, 1, 0.0), (64.0, 1, 0.5), (74.0, 1, 1.0),
            (84.0, 1, 0.5))
    names = ("inflate", "half_down", "deflate", "half_up", "inflate_again", "half_down_again")
    events = tuple(Event(n, t, t + 10.0) for n, (t, _, _) in zip(names, cmds))
    return Protocol(
        name="revisit7", layout="hex7", sleeve=True, duration_s=96.0,
        initial_inflation_s=3.5, listener=0, commands=cmds, events=events)


BUILTIN = {"validation7": validation7, "rotate7": rotate7, "revisit7": revisit7}


def _where(source, key):
    return f"{source}: {key}"


def _num(source, key, v, *, nonneg=False, level=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise InputError(f"{_where(source, key)} = {v!r}: expected a finite number")
    if nonneg and v < 0:
        raise InputError(f"{_where(source, key)} = {v!r}: expected a time >= 0 s")
    if level and not 0 <= v <= 1:
        raise InputError(f"{_where(source, key)} = {v!r}: expected a level in [0, 1]")
    return float(v)


def _int(source, key, v):
    if isinstance(v, bool) or not isinstance(v, int):
        raise InputError(f"{_where(source, key)} = {v!r}: expected an integer module id")
    return int(v)


def protocol_from_dict(raw: dict, source: str = "protocol", base_dir: str = ".") -> Protocol:
    """Validate a parsed protocol document (see the module docstring)."""
    extra = set(raw) - _TOP_KEYS
    if extra:
        raise InputError(f"{source}: unknown key {sorted(extra)[0]!r}; expected one of "
                         f"{', '.join(sorted(_TOP_KEYS))}")
    for key in ("name", "duration_s"):
        if key not in raw:
            raise InputError(f"{source}: missing key {key!r}")
    name = raw["name"]
    if not isinstance(name, str) or not name:
        raise InputError(f"{source}: name = {name!r}: expected a non-empty string")
    if ("layout" in raw) == ("centres" in raw):
        raise InputError(f"{source}: expected exactly one of 'layout' or 'centres'")
    layout = raw.get("layout")
    if layout is not None and (not isinstance(layout, str) or not layout):
        raise InputError(f"{source}: layout = {layout!r}: expected hex7, sheet:CxR, single "
                         "or a layout CSV path")
    centres = rows = None
    if "centres" in raw:
        c = raw["centres"]
        if (not isinstance(c, list) or not c or not all(
                isinstance(p, list) and len(p) == 2 for p in c)):
            raise InputError(f"{source}: centres = {c!r}: expected a list of [x, y] pairs")
        centres = tuple((_num(source, "centres", p[0]), _num(source, "centres", p[1]))
                        for p in c)
        if "rows" in raw:
            r = raw["rows"]
            if not isinstance(r, list) or len(r) != len(c):
                raise InputError(f"{source}: rows = {r!r}: expected one integer per centre")
            rows = tuple(_int(source, "rows", v) for v in r)
    elif "rows" in raw:
        raise InputError(f"{source}: rows given without centres")
    sleeve = raw.get("sleeve", False)
    if not isinstance(sleeve, bool):
        raise InputError(f"{source}: sleeve = {sleeve!r}: expected true or false")
    if ("initial_inflation_s" in raw) == ("initial_levels" in raw):
        raise InputError(f"{source}: expected exactly one of 'initial_inflation_s' or "
                         "'initial_levels'")
    infl = None
    lv = None
    if "initial_inflation_s" in raw:
        infl = _num(source, "initial_inflation_s", raw["initial_inflation_s"], nonneg=True)
    else:
        lv = raw["initial_levels"]
        if isinstance(lv, str):
            if lv != "bent":
                raise InputError(f"{source}: initial_levels = {lv!r}: expected a level, a "
                                 "list of levels or 'bent'")
        elif isinstance(lv, list):
            lv = tuple(_num(source, "initial_levels", v, level=True) for v in lv)
        else:
            lv = _num(source, "initial_levels", lv, level=True)
    duration = _num(source, "duration_s", raw["duration_s"], nonneg=True)
    listener = _int(source, "listener", raw.get("listener", 0))
    cmds = raw.get("command", [])
    if not isinstance(cmds, list):
        raise InputError(f"{source}: command = {cmds!r}: expected [[command]] tables")
    commands = []
    for n, c in enumerate(cmds):
        w = f"command {n + 1}"
        if not isinstance(c, dict) or set(c) != set(_COMMAND_KEYS):
            raise InputError(f"{source}: {w} = {c!r}: expected exactly the keys "
                             f"{', '.join(_COMMAND_KEYS)}")
        commands.append((_num(source, f"{w} time_s", c["time_s"], nonneg=True),
                         _int(source, f"{w} module", c["module"]),
                         _num(source, f"{w} target_level", c["target_level"], level=True)))
    evs = raw.get("event", [])
    if not isinstance(evs, list):
        raise InputError(f"{source}: event = {evs!r}: expected [[event]] tables")
    events = []
    for n, e in enumerate(evs):
        w = f"event {n + 1}"
        if not isinstance(e, dict) or set(e) != set(_EVENT_KEYS):
            raise InputError(f"{source}: {w} = {e!r}: expected exactly the keys "
                             f"{', '.join(_EVENT_KEYS)}")
        if not isinstance(e["name"], str) or not e["name"]:
            raise InputError(f"{source}: {w} name = {e['name']!r}: expected a non-empty string")
        t = _num(source, f"{w} time_s", e["time_s"], nonneg=True)
        t1 = _num(source, f"{w} window_end_s", e["window_end_s"], nonneg=True)
        if not t1 > t:
            raise InputError(f"{source}: {w} window_end_s = {t1}: expected > time_s = {t}")
        if t1 > duration:
            raise InputError(f"{source}: {w} window_end_s = {t1}: expected <= duration_s = "
                             f"{duration}")
        events.append(Event(e["name"], t, t1))
    p = Protocol(name=name, layout=layout, sleeve=sleeve, duration_s=duration,
                 commands=tuple(commands), initial_inflation_s=infl, initial_levels=lv,
                 listener=listener, events=tuple(events), centres=centres, rows=rows,
                 base_dir=base_dir)
    check_protocol(p, source)
    return p


def check_protocol(p: Protocol, source: str = "protocol") -> Layout:
    """Check what needs the layout: module ids and the number of initial levels."""
    try:
        layout = p.build_layout()
    except InputError as e:
        raise InputError(f"{source}: layout: {e}") from None
    m = layout.n_modules
    if not 0 <= p.listener < m:
        raise InputError(f"{source}: listener = {p.listener}: expected a module id 0..{m - 1}")
    for n, (_, mod, _) in enumerate(p.commands):
        if not -1 <= mod < m:
            raise InputError(f"{source}: command {n + 1} module = {mod}: expected -1 (all) or "
                             f"0..{m - 1}")
    if isinstance(p.initial_levels, tuple) and len(p.initial_levels) != m:
        raise InputError(f"{source}: initial_levels has {len(p.initial_levels)} levels; "
                         f"expected one per module ({m})")
    if p.initial_levels == "bent" and layout.n_rows == 0:
        raise InputError(f"{source}: initial_levels = 'bent': layout has no rows")
    if p.sleeve and m < 2:
        raise InputError(f"{source}: sleeve = true needs at least 2 modules; got {m}")
    return layout


def load_protocol(spec: str | Path) -> Protocol:
    """A built-in protocol name (``validation7``) or a protocol TOML file."""
    if str(spec) in BUILTIN:
        return BUILTIN[str(spec)]()
    p = Path(spec)
    if not p.exists():
        raise InputError(f"protocol {str(spec)!r}: not a built-in protocol "
                         f"({', '.join(BUILTIN)}) or an existing file")
    from .textfile import read_text
    try:
        raw = tomllib.loads(read_text(p, "protocol file"))
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"protocol file {p}: malformed TOML ({e})") from None
    return protocol_from_dict(raw, str(p), base_dir=str(p.parent))


def _f(v: float) -> str:
    return repr(float(v))


def protocol_to_toml(p: Protocol) -> str:
    """The protocol in the file format above (exact float round trip via repr)."""
    q = lambda s: '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'  # noqa: E731
    out = [f"name = {q(p.name)}"]
    if p.centres is not None:
        out.append("centres = [" + ", ".join(f"[{_f(x)}, {_f(y)}]" for x, y in p.centres) + "]")
        if p.rows is not None:
            out.append("rows = [" + ", ".join(str(int(r)) for r in p.rows) + "]")
    else:
        out.append(f"layout = {q(p.layout)}")
    out.append(f"sleeve = {'true' if p.sleeve else 'false'}")
    if p.initial_inflation_s is not None:
        out.append(f"initial_inflation_s = {_f(p.initial_inflation_s)}")
    elif isinstance(p.initial_levels, str):
        out.append(f"initial_levels = {q(p.initial_levels)}")
    elif isinstance(p.initial_levels, tuple):
        out.append("initial_levels = [" + ", ".join(_f(v) for v in p.initial_levels) + "]")
    else:
        out.append(f"initial_levels = {_f(p.initial_levels)}")
    out.append(f"duration_s = {_f(p.duration_s)}")
    out.append(f"listener = {int(p.listener)}")
    for t, m, s in p.commands:
        out += ["", "[[command]]", f"time_s = {_f(t)}", f"module = {int(m)}",
                f"target_level = {_f(s)}"]
    for e in p.events:
        out += ["", "[[event]]", f"name = {q(e.name)}", f"time_s = {_f(e.time_s)}",
                f"window_end_s = {_f(e.window_end_s)}"]
    return "\n".join(out) + "\n"


def run_protocol(p: Protocol, params, *, progress=None, keep_positions: bool = True,
                 sensors: bool = True):
    """Simulate the protocol; returns (network, initial levels, SimulationLog). ``sensors``:
    see ``actuation.simulate``."""
    from .actuation import simulate
    from .network import network_for
    layout = check_protocol(p)
    s0 = p.levels(layout, params)
    net = network_for(layout, params, s0, sleeve=p.sleeve)
    log = simulate(net, params, s0, p.schedule(layout.n_modules), p.duration_s,
                   keep_positions=keep_positions, progress=progress, sensors=sensors)
    return net, s0, log
