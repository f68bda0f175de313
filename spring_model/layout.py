"""Module layouts: where the modules sit and which touch (paper Sec. IV).

Conventions fixed for every foamsim package:
- Centres are kept in *lattice units*: touching modules are 1 apart. Geometry in mm is
  ``centres * 2 * radius``.
- Hexagon vertex (sensor) j of every module points at angle 60 deg * j from +x, at the
  neighbour in that direction; paper sensor j+1 is our sensor j.
- ``hex7``: module 0 at the centre, module k = 1..6 at angle 60 deg * (k-1).
- ``sheet:CxR``: C modules per row, R rows, numbered row-major from the bottom row (row 0),
  left to right; odd rows shifted right by half a spacing (one module radius); row pitch
  sqrt(3)/2 spacings (r * sqrt(3) in radii).
- A layout file is a CSV with header ``x,y`` (optional third column ``row``), one module per
  line in id order, coordinates in lattice units.
"""
from __future__ import annotations

import csv
import io
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from .errors import InputError
from .textfile import read_text

MAX_MODULES = 1_100_000       # layouts up to 1.1 million modules (a 1000 x 1000 sheet fits)
MAX_COORDINATE = 1e6          # |centre coordinate| [lattice units]

SQRT3 = math.sqrt(3.0)
DIRECTIONS = np.array([[math.cos(math.pi / 3 * j), math.sin(math.pi / 3 * j)] for j in range(6)])
_CONTACT_TOL = 0.05      # touching when |d - 1| < 5 % of the spacing
_ANGLE_TOL = math.radians(2.0)


@dataclass(frozen=True)
class Layout:
    """Immutable module layout.

    name : str
    centres : (M, 2) float, lattice units
    rows : (M,) int, row index for sheets, -1 otherwise
    neighbour : (M, 6) int, module touching sensor j, or -1
    """
    name: str
    centres: np.ndarray
    rows: np.ndarray
    neighbour: np.ndarray

    @property
    def n_modules(self) -> int:
        return len(self.centres)

    @property
    def n_rows(self) -> int:
        return int(self.rows.max()) + 1 if (self.rows >= 0).any() else 0


def _freeze(*arrays):
    for a in arrays:
        a.setflags(write=False)


def from_centres(name: str, centres, rows=None, *, max_modules: int | None = MAX_MODULES) -> Layout:
    """Build a layout from centres in lattice units; finds contacts, refuses overlaps.
    max_modules : refuse more modules (None: no limit)."""
    c = np.asarray(centres, dtype=float)
    if c.ndim != 2 or c.shape[1] != 2 or len(c) == 0:
        raise InputError(f"layout {name}: centres have shape {c.shape}; expected (M, 2), M >= 1")
    if not np.isfinite(c).all():
        raise InputError(f"layout {name}: centres contain NaN or infinity; expected finite numbers")
    if np.abs(c).max() > MAX_COORDINATE:
        raise InputError(f"layout {name}: centre coordinate {np.abs(c).max():.3g}; expected "
                         f"|x|, |y| <= {MAX_COORDINATE:g} lattice units")
    if max_modules is not None and len(c) > max_modules:
        raise InputError(f"layout {name}: {len(c)} modules; expected at most {max_modules}")
    m = len(c)
    nb = -np.ones((m, 6), dtype=np.int64)
    if m > 1:
        tree = cKDTree(c)
        close = tree.query_pairs(1.0 - _CONTACT_TOL, output_type="ndarray")
        if len(close):
            a, b = close[0]
            d = np.linalg.norm(c[b] - c[a])
            raise InputError(f"layout {name}: overlapping centres, modules {a} and {b} are {d:.3g} "
                             f"apart; expected >= 1 lattice unit (touching) or more")
        pairs = tree.query_pairs(1.0 + _CONTACT_TOL, output_type="ndarray")
        if len(pairs):
            d = c[pairs[:, 1]] - c[pairs[:, 0]]
            ang = np.arctan2(d[:, 1], d[:, 0]) % (2 * math.pi)
            j = np.rint(ang / (math.pi / 3)).astype(int) % 6
            off = np.abs(((ang - j * math.pi / 3) + math.pi) % (2 * math.pi) - math.pi)
            bad = np.flatnonzero(off > _ANGLE_TOL)
            if len(bad):
                a, b = pairs[bad[0]]
                raise InputError(f"layout {name}: modules {a} and {b} touch at "
                                 f"{math.degrees(ang[bad[0]]):.1f} deg; expected a multiple of 60 deg")
            nb[pairs[:, 0], j] = pairs[:, 1]
            nb[pairs[:, 1], (j + 3) % 6] = pairs[:, 0]
    r = -np.ones(m, dtype=np.int64) if rows is None else np.asarray(rows, dtype=np.int64)
    _freeze(c, r, nb)
    return Layout(name=name, centres=c, rows=r, neighbour=nb)


def single() -> Layout:
    return from_centres("single", [[0.0, 0.0]])


def hex7() -> Layout:
    c = [[0.0, 0.0]] + [list(DIRECTIONS[k]) for k in range(6)]
    return from_centres("hex7", c)


def sheet(cols: int, rows: int, *, max_modules: int | None = MAX_MODULES) -> Layout:
    """C x R sheet, row-major from the bottom row; odd rows shifted right by 1/2 spacing.
    max_modules : refuse larger sheets before building them (None: no limit)."""
    if cols < 1 or rows < 1:
        raise InputError(f"sheet:{cols}x{rows}: expected at least 1 column and 1 row")
    if max_modules is not None and cols * rows > max_modules:
        raise InputError(f"sheet:{cols}x{rows}: {cols * rows} modules; expected at most "
                         f"{max_modules}")
    i, r = np.meshgrid(np.arange(cols), np.arange(rows))
    x = i.ravel() + 0.5 * (r.ravel() % 2)
    y = r.ravel() * SQRT3 / 2
    return from_centres(f"sheet:{cols}x{rows}", np.column_stack([x, y]), rows=r.ravel(),
                        max_modules=None)


def square_sheet(n_modules: int) -> Layout:
    """About-square sheet of about n modules (equal width and height in mm)."""
    rows = max(1, round(math.sqrt(n_modules * SQRT3 / 2)))
    cols = max(1, math.ceil(n_modules / rows))
    return sheet(cols, rows, max_modules=None)


def read_layout_file(path: str | Path, *, max_modules: int | None = MAX_MODULES) -> Layout:
    p = Path(path)
    if not p.exists():
        raise InputError(f"layout {str(p)!r}: not single, hex7, sheet:CxR or an existing file")
    rd = csv.reader(io.StringIO(read_text(p, "layout file"), newline=""))
    header = [h.strip() for h in next(rd, [])]
    if header not in (["x", "y"], ["x", "y", "row"]):
        raise InputError(f"layout file {p}: header {','.join(header)!r}; expected 'x,y' or "
                         "'x,y,row'")
    cen, rows = [], []
    for n, line in enumerate(rd, start=2):
        if not line or all(not s.strip() for s in line):
            continue
        if len(line) != len(header):
            raise InputError(f"layout file {p} line {n}: {len(line)} fields; expected "
                             f"{len(header)}")
        try:
            cen.append([float(line[0]), float(line[1])])
            if len(header) == 3:
                rows.append(int(line[2]))
        except ValueError:
            raise InputError(f"layout file {p} line {n}: {','.join(line)!r}; expected "
                             "numbers") from None
    return from_centres(str(p), cen, rows if rows else None, max_modules=max_modules)


def parse_layout(spec: str, *, max_modules: int | None = MAX_MODULES) -> Layout:
    """``single`` | ``hex7`` | ``sheet:CxR`` | path to a layout CSV.
    max_modules : refuse layouts with more modules, before building them (None: no limit)."""
    if spec == "single":
        return single()
    if spec == "hex7":
        return hex7()
    m = re.fullmatch(r"sheet:(\d+)x(\d+)", spec)
    if m:
        return sheet(int(m.group(1)), int(m.group(2)), max_modules=max_modules)
    if spec.startswith("sheet:"):
        raise InputError(f"layout {spec}: expected sheet:CxR with whole numbers, e.g. sheet:19x11")
    return read_layout_file(spec, max_modules=max_modules)


def bent_levels(layout: Layout):
    """Paper Sec. V-B 'bent': row i of R rows at level (i+1)/R.

    The paper inflates row i to i/11 of the maximum radius, which would put row 0 at zero
    radius; we shift by one row so every row is inflated and the top row is at level 1.
    """
    if layout.n_rows == 0:
        raise InputError(f"setpoints 'bent': layout {layout.name} has no rows; expected a sheet")
    return (layout.rows + 1) / layout.n_rows


def parse_setpoints(spec: str, layout: Layout) -> np.ndarray:
    """``LEVEL`` | ``bent`` | file with one level per module id (one number per line)."""
    if spec == "bent":
        levels = bent_levels(layout)
    else:
        try:
            value = float(spec)
        except ValueError:
            value = None
        if value is not None:
            levels = np.full(layout.n_modules, value)
        else:
            p = Path(spec)
            if not p.exists():
                raise InputError(f"setpoints {spec!r}: expected a level in [0, 1], 'bent' or a "
                                 "file")
            vals = []
            for n, line in enumerate(read_text(p, "setpoints file").splitlines(), start=1):
                s = line.split("#")[0].strip()
                if not s:
                    continue
                try:
                    vals.append(float(s))
                except ValueError:
                    raise InputError(f"setpoints file {p} line {n}: {s!r}; expected a "
                                     "level") from None
            if len(vals) != layout.n_modules:
                raise InputError(f"setpoints file {p}: {len(vals)} levels; expected one per module "
                                 f"({layout.n_modules})")
            levels = np.array(vals)
    return check_levels(levels, layout.n_modules)


def check_levels(levels, n_modules: int) -> np.ndarray:
    s = np.asarray(levels, dtype=float)
    if s.shape != (n_modules,):
        raise InputError(f"levels have shape {s.shape}; expected ({n_modules},)")
    bad = np.flatnonzero(~np.isfinite(s) | (s < 0) | (s > 1))
    if len(bad):
        raise InputError(f"level {s[bad[0]]!r} of module {bad[0]}: expected a level in [0, 1]")
    return s
