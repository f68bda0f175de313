"""Model parameters: one TOML file, read into frozen records (units mm, N, s).

The documented defaults live in ``default_params.toml`` beside this module; every key's
source (paper or ours) is written there.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from .errors import InputError

WEIGHTINGS = ("linear", "unweighted", "local")
COMPRESSIONS = ("vector", "magnitude", "squeeze")
ATTACHMENTS = ("shared", "link")
MODELS = ("spring", "pneumatic")


@dataclass(frozen=True)
class ModuleParams:
    """``model`` "spring": internal springs carry the inflation (the paper's model);
    "pneumatic": sealed air in a membrane around a rigid core (``physics.PneumaticTerm``),
    the internal-spring keys unused."""
    r_min: float                 # [mm]
    r_max: float                 # [mm]
    k_membrane: float            # [N/mm]
    k_internal_min: float        # [N/mm] at level 0
    k_internal_max: float        # [N/mm] at level 1
    membrane_rest_length: float  # [mm]
    inflation_rate: float        # [mm/s]
    deflation_rate: float        # [mm/s]
    model: str = "spring"
    core_radius: float = 20.0    # [mm] pneumatic: the rigid core the membrane cannot pass
    k_core: float = 100.0        # [N/mm] pneumatic: core contact penalty and centring
    k_bend: float = 0.25         # [N mm/rad] pneumatic: membrane wall bending at a node
    depth: float = 84.0          # [mm] pneumatic: module height (the air's out-of-plane size)
    ambient_pressure: float = 0.101325   # [MPa] pneumatic: absolute pressure outside

    @property
    def pneumatic(self) -> bool:
        return self.model == "pneumatic"


@dataclass(frozen=True)
class SensorParams:
    A: float
    weighting: str
    compression: str


@dataclass(frozen=True)
class SleeveParams:
    stiffness: float       # [N/mm]
    rest_perimeter: float  # [mm]; 0 = perimeter at the initial state


@dataclass(frozen=True)
class BoundaryParams:
    max_perimeter: float   # [mm]; 0 = none
    stiffness: float       # [N/mm]


@dataclass(frozen=True)
class AttachmentParams:
    mode: str
    k_link: float          # [N/mm]


@dataclass(frozen=True)
class GasParams:
    """A fixed amount of air in each module (an extension, off by default): isothermal on the
    area of the module's 6 perimeter nodes, its pressure at the free state carried by the
    springs (``physics.gas_term``)."""
    fraction: float        # [-] 0 = no gas; 1 = an ideal gas in a cavity of fixed height
    pressure: float        # [MPa] absolute pressure of the air at the free state
    depth: float           # [mm] module height (the cavity's out-of-plane size)


@dataclass(frozen=True)
class SolverParams:
    gtol: float            # [N]
    max_iterations: int


@dataclass(frozen=True)
class ActuationParams:
    dt: float              # [s]


@dataclass(frozen=True)
class ConsensusParams:
    alpha: float


@dataclass(frozen=True)
class Params:
    module: ModuleParams
    sensor: SensorParams
    sleeve: SleeveParams
    boundary: BoundaryParams
    attachment: AttachmentParams
    gas: GasParams
    solver: SolverParams
    actuation: ActuationParams
    consensus: ConsensusParams

    def replace(self, **changes: dict) -> "Params":
        """Copy with some fields of some tables changed: ``p.replace(sensor={"A": 0.5})``."""
        tables = {}
        for table, fields in changes.items():
            if not hasattr(self, table):
                raise InputError(f"unknown parameter table [{table}]")
            tables[table] = _make(table, {**dataclasses.asdict(getattr(self, table)), **fields})
        p = dataclasses.replace(self, **tables)
        _check_combination(p, "parameters")
        return p

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


_TABLES = {
    "module": ModuleParams, "sensor": SensorParams, "sleeve": SleeveParams,
    "boundary": BoundaryParams, "attachment": AttachmentParams, "gas": GasParams,
    "solver": SolverParams,
    "actuation": ActuationParams, "consensus": ConsensusParams,
}
# Keys a user file may leave out (value: default, None = derived).
_OPTIONAL = {
    ("module", "membrane_rest_length"): None,
    ("module", "model"): "spring",
    ("module", "core_radius"): 20.0,
    ("module", "k_core"): 100.0,
    ("module", "k_bend"): 0.25,
    ("module", "depth"): 84.0,
    ("module", "ambient_pressure"): 0.101325,
    ("boundary", "max_perimeter"): 0.0,
    ("boundary", "stiffness"): 100.0,
    ("attachment", "mode"): "shared",
    ("attachment", "k_link"): 20.0,
    ("solver", "max_iterations"): 200,
    ("gas", "fraction"): 0.0,
    ("gas", "pressure"): 0.101325,
    ("gas", "depth"): 84.0,
}
_OPTIONAL_TABLES = ("boundary", "attachment", "gas")


def _number(where: str, value, *, positive=False, nonneg=False, integer=False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{where} = {value!r}: expected a number")
    if not math.isfinite(value):
        raise InputError(f"{where} = {value!r}: expected a finite number")
    if integer and (not isinstance(value, int) or value < 1):
        raise InputError(f"{where} = {value!r}: expected a positive integer")
    if positive and value <= 0:
        raise InputError(f"{where} = {value!r}: expected a positive number")
    if nonneg and value < 0:
        raise InputError(f"{where} = {value!r}: expected a number >= 0")
    return int(value) if integer else float(value)


def _choice(where: str, value, choices) -> str:
    if value not in choices:
        raise InputError(f"{where} = {value!r}: expected one of {', '.join(choices)}")
    return value


def _make(table: str, d: dict):
    w = lambda k: f"[{table}] {k}"  # noqa: E731
    if table == "module":
        m = {k: _number(w(k), d[k], positive=True) for k in
             ("r_min", "r_max", "k_membrane", "k_internal_min", "k_internal_max",
              "inflation_rate", "deflation_rate", "core_radius", "k_core", "depth",
              "ambient_pressure")}
        m["model"] = _choice(w("model"), d["model"], MODELS)
        m["k_bend"] = _number(w("k_bend"), d["k_bend"], nonneg=True)
        mrl = d.get("membrane_rest_length")
        m["membrane_rest_length"] = (m["r_min"] if mrl is None
                                     else _number(w("membrane_rest_length"), mrl, positive=True))
        if m["r_max"] <= m["r_min"]:
            raise InputError(f"[module] r_max = {m['r_max']}: expected > r_min = {m['r_min']}")
        if m["model"] == "pneumatic" and m["core_radius"] >= m["r_min"]:
            raise InputError(f"[module] core_radius = {m['core_radius']}: expected < r_min = "
                             f"{m['r_min']} mm (the core sits inside the deflated membrane)")
        if m["k_internal_min"] > m["k_internal_max"]:
            raise InputError(f"[module] k_internal_min = {m['k_internal_min']}: expected <= "
                             f"k_internal_max = {m['k_internal_max']} (k_i rises with level)")
        return ModuleParams(**m)
    if table == "sensor":
        return SensorParams(A=_number(w("A"), d["A"], nonneg=True),
                            weighting=_choice(w("weighting"), d["weighting"], WEIGHTINGS),
                            compression=_choice(w("compression"), d["compression"], COMPRESSIONS))
    if table == "sleeve":
        return SleeveParams(stiffness=_number(w("stiffness"), d["stiffness"], positive=True),
                            rest_perimeter=_number(w("rest_perimeter"), d["rest_perimeter"],
                                                   nonneg=True))
    if table == "boundary":
        return BoundaryParams(max_perimeter=_number(w("max_perimeter"), d["max_perimeter"],
                                                    nonneg=True),
                              stiffness=_number(w("stiffness"), d["stiffness"], positive=True))
    if table == "attachment":
        return AttachmentParams(mode=_choice(w("mode"), d["mode"], ATTACHMENTS),
                                k_link=_number(w("k_link"), d["k_link"], positive=True))
    if table == "gas":
        return GasParams(fraction=_number(w("fraction"), d["fraction"], nonneg=True),
                         pressure=_number(w("pressure"), d["pressure"], positive=True),
                         depth=_number(w("depth"), d["depth"], positive=True))
    if table == "solver":
        return SolverParams(gtol=_number(w("gtol"), d["gtol"], positive=True),
                            max_iterations=_number(w("max_iterations"), d["max_iterations"],
                                                   integer=True))
    if table == "actuation":
        return ActuationParams(dt=_number(w("dt"), d["dt"], positive=True))
    if table == "consensus":
        return ConsensusParams(alpha=_number(w("alpha"), d["alpha"], nonneg=True))
    raise InputError(f"unknown parameter table [{table}]")


def _check_combination(p: "Params", source: str) -> None:
    if p.module.pneumatic and p.gas.fraction > 0:
        raise InputError(f"{source}: [gas] fraction = {p.gas.fraction:g} with [module] model = "
                         "'pneumatic': the pneumatic module has its own air; expected "
                         "fraction = 0")


def params_from_dict(raw: dict, source: str = "parameters") -> Params:
    """Validate a parsed TOML document; every required key must be present, none unknown."""
    unknown = set(raw) - set(_TABLES)
    if unknown:
        raise InputError(f"{source}: unknown table [{sorted(unknown)[0]}]; "
                         f"expected {', '.join(_TABLES)}")
    tables = {}
    for table, cls in _TABLES.items():
        if table not in raw:
            if table in _OPTIONAL_TABLES:
                raw = {**raw, table: {}}
            else:
                raise InputError(f"{source}: missing table [{table}]")
        d = raw[table]
        if not isinstance(d, dict):
            raise InputError(f"{source}: [{table}] must be a table, got {d!r}")
        fields = {f.name for f in dataclasses.fields(cls)}
        extra = set(d) - fields
        if extra:
            raise InputError(f"{source}: unknown key [{table}] {sorted(extra)[0]}; "
                             f"expected one of {', '.join(sorted(fields))}")
        full = dict(d)
        for name in fields:
            if name not in full:
                if (table, name) in _OPTIONAL:
                    full[name] = _OPTIONAL[(table, name)]
                else:
                    raise InputError(f"{source}: missing key [{table}] {name}")
        tables[table] = _make(table, full)
    p = Params(**tables)
    _check_combination(p, source)
    return p


def default_params_text() -> str:
    return resources.files(__package__).joinpath("default_params.toml").read_text()


def default_params() -> Params:
    return params_from_dict(tomllib.loads(default_params_text()), "default_params.toml")


def preset_names() -> tuple[str, ...]:
    """Names of the shipped parameter files (``presets/NAME.toml`` beside this module)."""
    d = resources.files(__package__).joinpath("presets")
    if not d.is_dir():
        return ()
    return tuple(sorted(f.name[:-5] for f in d.iterdir() if f.name.endswith(".toml")))


def preset_text(name: str) -> str:
    if name not in preset_names():
        raise InputError(f"parameter preset {name!r}: no such preset; expected one of "
                         f"{', '.join(preset_names())}")
    return resources.files(__package__).joinpath("presets", f"{name}.toml").read_text()


def load_params(path: str | Path | None) -> Params:
    """Read and validate a parameter file; ``None`` gives the documented defaults. A bare name
    (no directory, no suffix) that is not an existing file selects a shipped preset."""
    if path is None:
        return default_params()
    p = Path(path)
    if str(path) and not p.exists() and p.name == str(path) and not p.suffix:
        if str(path) in preset_names():
            text = preset_text(str(path))
            return params_from_dict(tomllib.loads(text), f"preset {path}")
        raise InputError(f"parameter file {str(path)!r}: no such file, and not a preset "
                         f"(expected a TOML path or one of {', '.join(preset_names())})")
    from .textfile import read_text
    try:
        raw = tomllib.loads(read_text(p, "parameter file"))
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"parameter file {p}: malformed TOML ({e})") from None
    return params_from_dict(raw, str(p))


# Level <-> physical quantities (paper Sec. IV-B: radius linear in inflation time).
def radius_of_level(level, m: ModuleParams):
    """Internal-spring rest length r(s) = r_min + s (r_max - r_min) [mm]."""
    return m.r_min + level * (m.r_max - m.r_min)


def k_internal_of_level(level, m: ModuleParams):
    """k_i(s), linear between k_internal_min and k_internal_max [N/mm] (paper Fig. 2e)."""
    return m.k_internal_min + level * (m.k_internal_max - m.k_internal_min)


def free_radius(level, m: ModuleParams):
    """A free module's equilibrium radius [mm]: spring model r* = (k_i r + k_m l0) /
    (k_i + k_m); pneumatic model r(s) itself (its air amount is solved for it,
    ``air_amount``)."""
    if m.pneumatic:
        return radius_of_level(level, m)
    ki = k_internal_of_level(level, m)
    return (ki * radius_of_level(level, m) + m.k_membrane * m.membrane_rest_length) / (
        ki + m.k_membrane)


def air_amount(level, m: ModuleParams):
    """Pneumatic model: the air n R T [N mm] that makes a free module's radius r(s).

    A free module is a regular hexagon of circumradius R (side R, area A = 3 sqrt(3)/2 R^2)
    with six membrane tensions T = k_m (R - l0). Isothermal air: p V = n R T, V = A depth.
    Virtual work of R: 6 T = (p - p_atm) depth dA/dR = (p - p_atm) depth 3 sqrt(3) R, so
    n R T = p A depth = (3 sqrt(3)/2) p_atm depth R^2 + 3 R T."""
    R = radius_of_level(np.asarray(level, dtype=float), m)
    T = m.k_membrane * (R - m.membrane_rest_length)
    return 1.5 * math.sqrt(3.0) * m.ambient_pressure * m.depth * R * R + 3.0 * R * T
