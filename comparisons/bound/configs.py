"""The envelope of configurations and its calibration / withheld split.

Families (every configuration is a layout, levels and sleeve flag):
- ``uniform``: hex7 at one level, 0.1 .. 1.0, with and without the sleeve;
- ``one_neighbour``: hex7 in the sleeve at level 0.5, module 1 at another level (as in the
  validation sequence; the sleeve rests at the all-0.5 state, elsewhere at the config's own
  levels, the spring model's ``network_for(initial_levels)``);
- ``random7``: hex7 with seeded random levels in [0.1, 1], with and without the sleeve;
- ``bent_sheet``: a 5 x 3 sheet, bent (row i at (i+1)/3), reversed, and half-bent.
The split withholds whole inflation levels of ``uniform`` (and their ``one_neighbour``
twins) and a whole family, chosen by a seeded rule recorded with the result: never
near-twins of calibration cases.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass

import numpy as np

from spring_model.layout import parse_layout

UNIFORM_LEVELS = tuple(round(0.1 * i, 1) for i in range(1, 11))
NEIGHBOUR_LEVELS = (0.0, 0.25, 0.75, 1.0)
FAMILIES = ("uniform", "one_neighbour", "random7", "bent_sheet")


@dataclass(frozen=True)
class Config:
    id: str
    family: str
    layout: str
    levels: tuple
    sleeve: bool
    sleeve_rest: tuple | None = None   # levels at which the sleeve is at rest (None: levels)

    def rest_levels(self) -> tuple:
        return self.sleeve_rest if self.sleeve_rest is not None else self.levels

    def key(self) -> str:
        """Stable hash of what defines the configuration (for result caches)."""
        return hashlib.sha256(json.dumps(asdict(self), sort_keys=True).encode()).hexdigest()[:16]


def envelope(seed: int = 5) -> list[Config]:
    out = []
    for sl in (False, True):
        for s in UNIFORM_LEVELS:
            out.append(Config(f"uniform_{s:.1f}{'_sleeve' if sl else ''}", "uniform", "hex7",
                              (s,) * 7, sl))
    for s in NEIGHBOUR_LEVELS:
        lv = [0.5] * 7
        lv[1] = s
        out.append(Config(f"one_neighbour_{s:.2f}", "one_neighbour", "hex7", tuple(lv), True,
                          sleeve_rest=(0.5,) * 7))
    rng = np.random.default_rng(seed)
    for k in range(6):
        lv = tuple(float(round(v, 3)) for v in rng.uniform(0.1, 1.0, 7))
        out.append(Config(f"random7_{k}", "random7", "hex7", lv, bool(k % 2)))
    lay = parse_layout("sheet:5x3")
    bent = (lay.rows + 1) / 3
    for name, lv in (("bent", bent), ("reversed", (3 - lay.rows) / 3),
                     ("half", 0.25 + 0.5 * bent)):
        out.append(Config(f"bent_sheet_{name}", "bent_sheet", "sheet:5x3",
                          tuple(float(round(v, 4)) for v in lv), False))
    return out


@dataclass(frozen=True)
class Split:
    calibration: tuple
    withheld: tuple
    rule: dict


def split(configs: list[Config], seed: int = 2026) -> Split:
    """Withhold 3 whole uniform levels (seeded; both sleeve variants, and the one-neighbour
    case at the nearest neighbour level) and the whole ``bent_sheet`` family."""
    rng = np.random.default_rng(seed)
    levels = sorted(rng.choice(UNIFORM_LEVELS[1:-1], size=3, replace=False).tolist())
    nb = sorted({min(NEIGHBOUR_LEVELS, key=lambda v: abs(v - s)) for s in levels})
    held = []
    for c in configs:
        if c.family == "bent_sheet":
            held.append(c.id)
        elif c.family == "uniform" and round(c.levels[0], 1) in [round(v, 1) for v in levels]:
            held.append(c.id)
        elif c.family == "one_neighbour" and c.levels[1] in nb:
            held.append(c.id)
    cal = [c.id for c in configs if c.id not in held]
    rule = {"seed": seed, "withheld_uniform_levels": levels, "withheld_neighbour_levels": nb,
            "withheld_families": ["bent_sheet"]}
    return Split(calibration=tuple(cal), withheld=tuple(held), rule=rule)
