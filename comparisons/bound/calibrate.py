"""Calibrate the spring model's free parameters to a reference on calibration configs only.

Equilibrium depends only on stiffness ratios, so k_membrane stays fixed (from the virtual
membrane pull); fitted: k_internal_min, k_internal_max, A, and an output scale (reference
Eq. 1 output ~ scale x spring output). Residuals: each quantity's error divided by that
quantity's RMS over the reference, so strains and forces weigh alike; radius and sensor
positions (x, y relative to the centre) by the RMS of the radius growth r - r_min, so that
geometry counts by how far the modules inflate, not by their size. ``contact_force`` and
``internal_force`` are not fitted (see QUANTITIES_FITTED).
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from spring_model.layout import parse_layout
from spring_model.network import network_for
from spring_model.params import Params
from spring_model.solvers import FastSolver, solve_equilibrium

from .configs import Config
from .quantities import spring_quantities

FITTED = ("k_internal_min", "k_internal_max", "A", "scale")
# Contact forces are compared, not fitted: the spring model's are 3-8x the FEM's wherever
# neighbours differ (one stiff internal spring sets both the free radius and the squeeze
# stiffness), and fitting them traded the geometry away (withheld radius RMS 3.2 mm instead
# of 0.05 mm with the defaults; `foamsim compare` at commit be92faf). What users read
# (geometry, strain, membrane force, Eq. 1 output) is what the calibration serves.
QUANTITIES_FITTED = ("radius", "rel_position", "membrane_strain", "hoop_force", "output")
GEOMETRIC = ("radius", "rel_position")   # normalised by the RMS inflation r - r_min
# The fit differentiates the equilibria by finite differences (relative step DIFF_STEP in log
# parameters), so the solves must be far tighter than the parameter file's gtol (1e-5 N):
# with it, a warm solve after a 1e-6 step could return its start unchanged (gradient already
# below gtol), a zero derivative that left r_max stuck at its start.
EVAL_GTOL = 1e-9     # [N]
DIFF_STEP = 1e-4


def with_theta(params: Params, theta) -> Params:
    kmin, kmax, A, _ = theta
    return params.replace(module={"k_internal_min": float(kmin), "k_internal_max": float(kmax)},
                          sensor={"A": float(A)})


class SpringEvaluator:
    """Spring-model quantities of many configurations, warm-started across parameter sets,
    solved to EVAL_GTOL."""

    def __init__(self, configs: list[Config], params: Params):
        self.configs = configs
        self.params = params
        self.nets, self.ws, self.x = [], [], []
        for c in configs:
            lay = parse_layout(c.layout)
            net = network_for(lay, params, np.array(c.rest_levels()), sleeve=c.sleeve)
            self.nets.append(net)
            self.ws.append(FastSolver(net))
            self.x.append(None)

    def quantities(self, params: Params, scale: float = 1.0) -> list[dict]:
        out = []
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            tight = params.replace(solver={"gtol": EVAL_GTOL})
            for i, c in enumerate(self.configs):
                lv = np.array(c.levels)
                r = solve_equilibrium(self.nets[i], lv, tight, x0=self.x[i], workspace=self.ws[i])
                self.x[i] = r.x
                q = spring_quantities(r.x, self.nets[i], lv, params)
                q["output"] = scale * q["output"]
                out.append(q)
        return out


@dataclass(frozen=True)
class Calibration:
    theta: dict
    cost: float
    nfev: int
    success: bool
    message: str


def calibrate(configs: list[Config], reference, params: Params, theta0=None,
              fixed: dict | None = None, extra=()) -> Calibration:
    """Least-squares fit of (k_internal_min, k_internal_max, A, scale) in log space.

    ``reference``: a list of per-config quantity dicts, or a callable A -> that list (the FEM
    side's Eq. 1 output depends on A, which stays the same on both sides). ``fixed``: names
    of FITTED held at the given values instead of fitted. ``extra``: further fitted
    parameters as (name, setter(params, value) -> params, initial value > 0), e.g. a spring-
    model extension's stiffness. Entries NaN in the reference (undefined there) are skipped.
    """
    fixed = dict(fixed or {})
    ev = SpringEvaluator(configs, params)
    ref_of = reference if callable(reference) else (lambda A: reference)
    ref0 = ref_of(params.sensor.A)
    masks = [{q: np.isfinite(np.ravel(r[q])) for q in QUANTITIES_FITTED} for r in ref0]
    norms = {q: float(np.sqrt(np.mean(np.concatenate(
        [np.ravel(r[q])[mk[q]] for r, mk in zip(ref0, masks)]) ** 2))) or 1.0
        for q in QUANTITIES_FITTED}
    grow = np.concatenate([np.ravel(r["radius"]) - params.module.r_min for r in ref0])
    for q in GEOMETRIC:
        norms[q] = float(np.sqrt(np.mean(grow ** 2))) or 1.0
    names = FITTED + tuple(e[0] for e in extra)
    t0 = np.array(list(theta0 if theta0 is not None else
                       [params.module.k_internal_min, params.module.k_internal_max,
                        max(params.sensor.A, 1e-3), 1.0]) + [e[2] for e in extra], dtype=float)
    free = [i for i, k in enumerate(names) if k not in fixed]

    def full(z):
        th = t0.copy()
        for i, k in enumerate(names):
            if k in fixed:
                th[i] = fixed[k]
        th[free] = np.exp(z)
        return th

    def params_of(th):
        p = with_theta(params, th[:4])
        for (name, setter, _), v in zip(extra, th[4:]):
            p = setter(p, float(v))
        return p

    def resid(z):
        th = full(z)
        qs = ev.quantities(params_of(th), scale=th[3])
        ref = ref_of(th[2])
        return np.concatenate([((np.ravel(m[q]) - np.ravel(r[q])) / norms[q])[mk[q]]
                               for m, r, mk in zip(qs, ref, masks) for q in QUANTITIES_FITTED])

    res = least_squares(resid, np.log(t0[free]), method="trf", x_scale=1.0, diff_step=DIFF_STEP,
                        xtol=1e-10, ftol=1e-12, gtol=1e-10, max_nfev=200)
    th = full(res.x)
    return Calibration(theta=dict(zip(names, map(float, th))), cost=float(res.cost),
                       nfev=int(res.nfev), success=bool(res.success), message=res.message)
