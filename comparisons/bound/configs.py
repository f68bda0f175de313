"""The envelope of configurations and its leave-one-family-out folds.

Families (every configuration is a layout, levels and sleeve flag):
- ``uniform``: hex7 at one level, 0.1 .. 1.0, with and without the sleeve;
- ``one_neighbour``: hex7 in the sleeve at level 0.5, module 1 at another level (as in the
  validation sequence; the sleeve rests at the all-0.5 state, elsewhere at the config's own
  levels, the spring model's ``network_for(initial_levels)``);
- ``random7``: hex7 with seeded random levels in [0.1, 1], with and without the sleeve;
- ``bent_sheet``: a 5 x 3 sheet, bent (row i at (i+1)/3), reversed, and half-bent;
- ``unequal``: hex7 with touching modules differing by >= 0.5 in several places at once (centre
  against ring, alternating ring, a pair of extremes), with and without the sleeve; none is a
  one-neighbour case.
``folds`` withholds each family in turn: calibrate on the others, measure on the one left out.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass

import numpy as np

from spring_model.layout import parse_layout

UNIFORM_LEVELS = tuple(round(0.1 * i, 1) for i in range(1, 11))
NEIGHBOUR_LEVELS = (0.0, 0.25, 0.75, 1.0)
FAMILIES = ("uniform", "one_neighbour", "random7", "bent_sheet", "unequal")
# unequal: (name, levels of modules 0..6 (0 the centre, 1..6 the ring), sleeve)
UNEQUAL = (
    ("centre_high", (0.9, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3), False),
    ("centre_low_sleeve", (0.2, 0.8, 0.8, 0.8, 0.8, 0.8, 0.8), True),
    ("alternating", (0.5, 0.2, 0.8, 0.2, 0.8, 0.2, 0.8), False),
    ("alternating_sleeve", (0.5, 0.8, 0.2, 0.8, 0.2, 0.8, 0.2), True),
    ("pair_sleeve", (0.5, 1.0, 0.3, 0.5, 0.5, 0.5, 0.5), True),
    ("split", (0.4, 0.9, 0.9, 0.9, 0.1, 0.1, 0.1), False),
)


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
    for name, lv, sl in UNEQUAL:
        out.append(Config(f"unequal_{name}", "unequal", "hex7", lv, sl))
    return out


@dataclass(frozen=True)
class Fold:
    """One leave-one-family-out fold: calibrate on ``calibration``, measure on ``withheld``."""
    withheld_family: str
    calibration: tuple
    withheld: tuple


def folds(configs: list[Config]) -> list[Fold]:
    """Every family present in ``configs`` withheld in turn (FAMILIES order)."""
    out = []
    for fam in FAMILIES:
        held = tuple(c.id for c in configs if c.family == fam)
        if held:
            out.append(Fold(fam, tuple(c.id for c in configs if c.family != fam), held))
    return out


def nearest_calibration(config: Config, calibration: list[Config]) -> dict:
    """The calibration configuration closest to ``config``: same layout, smallest max level
    difference over the modules (None when no calibration configuration has its layout)."""
    same = [c for c in calibration if c.layout == config.layout]
    if not same:
        return {"config": None, "max_level_difference": None, "same_sleeve": None}
    d = [float(np.max(np.abs(np.subtract(c.levels, config.levels)))) for c in same]
    k = int(np.argmin(d))
    return {"config": same[k].id, "max_level_difference": d[k],
            "same_sleeve": same[k].sleeve == config.sleeve}
