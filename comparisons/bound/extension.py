"""Candidate spring-model extensions for the largest error sources, each calibrated like the
base model (k_membrane fixed from the FEM pull; k_internal_min/max and the extension's own
parameter fitted on a fold's calibration set only; A is never fitted).

- ``prestressed_internal``: the internal spring's rest radius at full inflation, r_max, is
  fitted too (r_min stays the deflated radius). In the paper's model one spring sets both the
  free radius r* = (k_i r + k_m l0) / (k_i + k_m) and how hard a module pushes back when
  squeezed, so stiff k_i (a right r*) means large contact forces. With r_max free, a soft
  internal spring with a longer rest radius keeps r* and makes the contact soft, like a
  gas-filled module (the FEM load cell's k(s) is 0.01-0.9 N/mm).
- ``link_contact``: a contact spring in place of the shared node: touching modules keep their
  own sensor nodes, joined by a zero-rest-length spring of fitted stiffness k_link (the
  spring model's ``[attachment] mode = "link"``), compliant like the FEM's bonded patch.

- ``gas``: air sealed in each module (``[gas] fraction`` fitted; ``physics.GasTerm``): the
  isothermal stiffness of a fixed amount of air against a change of the module's area, its
  free-state pressure carried by the springs, so the free radius stays r*(s). The FEM's
  modules are gas-filled rings; this gives the spring model the same kind of area stiffness.
  Off in the default mechanics; the folds' evidence decides whether to switch it on.

None changes Eq. (1); all are parameter-file settings of the model. In each fold every
candidate that addresses the top-ranked calibration source is fitted on that calibration set,
and the one with the lowest calibration cost is taken (``choose_fitted``).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from spring_model.params import Params

from .calibrate import Calibration, calibrate, fitted_names, with_theta


@dataclass(frozen=True)
class Candidate:
    name: str
    description: str
    targets: tuple               # error-source names (compare.SOURCES) it addresses
    parameter: str
    initial: float
    setter: Callable
    prepare: Callable = lambda p: p
    lower: float | None = None     # the parameter's lower bound in the fit (None: > 0)
    models: tuple = ("spring",)    # the module models it extends


CANDIDATES = (
    Candidate("prestressed_internal",
              "internal springs pre-stressed: rest radius at full inflation r_max fitted, so "
              "the squeeze stiffness k_i and the free radius decouple",
              ("stronger_neighbour", "weaker_neighbour", "similar_neighbour", "sleeve",
               "high_inflation"),
              "r_max", 50.0, lambda p, v: p.replace(module={"r_max": v})),
    Candidate("link_contact",
              "contact spring in place of the shared node: modules keep their own sensor "
              "nodes joined by a zero-length spring of fitted stiffness k_link",
              ("stronger_neighbour", "weaker_neighbour", "similar_neighbour"),
              "k_link", 20.0, lambda p, v: p.replace(attachment={"k_link": v}),
              lambda p: p.replace(attachment={"mode": "link"}), models=("spring", "pneumatic")),
    Candidate("wall_bending",
              "the pneumatic module's wall bending stiffness k_bend fitted (the FEM ring's wall "
              "resists a change of its curvature at the contacts)",
              ("stronger_neighbour", "weaker_neighbour", "similar_neighbour", "sleeve",
               "high_inflation"),
              "k_bend", 0.25, lambda p, v: p.replace(module={"k_bend": v}), lower=1e-3,
              models=("pneumatic",)),
    Candidate("gas",
              "air sealed in each module: the isothermal area stiffness of a fixed gas amount "
              "(fraction of an ideal gas in a cavity of fixed height) fitted, free radius kept",
              ("stronger_neighbour", "weaker_neighbour", "similar_neighbour", "sleeve",
               "high_inflation"),
              # from its lower bound 1e-3 (an area stiffness ~0.1 % of the sealed module's;
              # at the bound means "no gas"): the fits went to 0, which log space cannot reach,
              # and from 0.5 the unequal fold stops at 0.49 above the base model's cost
              # (22.84 vs 22.05); from the bound it starts at (nearly) the base fit
              "gas_fraction", 1e-3, lambda p, v: p.replace(gas={"fraction": v}), lower=1e-3),
)


def calibrate_candidate(cand: Candidate, cal_configs, reference, params_km: Params,
                        base_theta: dict, cached: Calibration | None = None) -> dict:
    """Fit one candidate on the calibration configs, from the base model's fitted values
    (``cached``: that fit's result from an earlier run of the same inputs, not refitted)."""
    p0 = cand.prepare(params_km)
    ex = (cand.parameter, cand.setter, cand.initial) + (() if cand.lower is None
                                                        else (cand.lower,))
    names = fitted_names(p0)
    cal = cached or calibrate(cal_configs, reference, p0,
                              theta0=[base_theta[k] for k in names], extra=(ex,))
    p = cand.setter(with_theta(p0, [cal.theta[k] for k in names]), cal.theta[cand.parameter])
    return {"name": cand.name, "description": cand.description, "targets": list(cand.targets),
            "theta": {**cal.theta, "cost": cal.cost, "success": cal.success},
            "fit": {"nfev": cal.nfev, "seconds": cal.seconds, "at_floor": list(cal.at_floor),
                    "at_cap": cal.at_cap, "message": cal.message}, "params": p,
            "perturbed": cal.perturbed, "calibration": cal}


def candidates_for(sources: list, model: str = "spring") -> list:
    """Every candidate of ``model`` addressing the highest-ranked source that any of them
    addresses (all of them if none does), in CANDIDATES order."""
    mine = [c for c in CANDIDATES if model in c.models]
    for s in sources:
        hit = [c for c in mine if s["name"] in c.targets]
        if hit:
            return hit
    return mine


def choose_fitted(fits: list) -> dict:
    """Of ``calibrate_candidate`` results on one calibration set, the lowest cost (ties: the
    first). Calibration data only: nothing withheld enters."""
    return min(fits, key=lambda f: f["theta"]["cost"])
