"""Calibrate the spring model's free parameters to a reference on calibration configs only.

Equilibrium depends only on stiffness ratios, so k_membrane stays fixed (from the virtual
membrane pull); fitted: k_internal_min, k_internal_max, A, and an output scale (reference
Eq. 1 output ~ scale x spring output). Residuals: each quantity's error divided by that
quantity's RMS over the reference, so strains and forces weigh alike.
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
QUANTITIES_FITTED = ("membrane_strain", "hoop_force", "contact_force", "output")


def with_theta(params: Params, theta) -> Params:
    kmin, kmax, A, _ = theta
    return params.replace(module={"k_internal_min": float(kmin), "k_internal_max": float(kmax)},
                          sensor={"A": float(A)})


class SpringEvaluator:
    """Spring-model quantities of many configurations, warm-started across parameter sets."""

    def __init__(self, configs: list[Config], params: Params):
        self.configs = configs
        self.params = params
        self.nets, self.ws, self.x = [], [], []
        for c in configs:
            lay = parse_layout(c.layout)
            net = network_for(lay, params, np.array(c.levels), sleeve=c.sleeve)
            self.nets.append(net)
            self.ws.append(FastSolver(net))
            self.x.append(None)

    def quantities(self, params: Params, scale: float = 1.0) -> list[dict]:
        out = []
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            for i, c in enumerate(self.configs):
                lv = np.array(c.levels)
                r = solve_equilibrium(self.nets[i], lv, params, x0=self.x[i], workspace=self.ws[i])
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


def calibrate(configs: list[Config], reference: list[dict], params: Params,
              theta0=None) -> Calibration:
    """Least-squares fit of (k_internal_min, k_internal_max, A, scale) in log space."""
    ev = SpringEvaluator(configs, params)
    norms = {q: float(np.sqrt(np.mean(np.concatenate(
        [np.ravel(r[q]) for r in reference]) ** 2))) or 1.0 for q in QUANTITIES_FITTED}
    t0 = np.array(theta0 if theta0 is not None else
                  [params.module.k_internal_min, params.module.k_internal_max,
                   max(params.sensor.A, 1e-3), 1.0], dtype=float)

    def resid(z):
        th = np.exp(z)
        qs = ev.quantities(with_theta(params, th), scale=th[3])
        return np.concatenate([(np.ravel(m[q]) - np.ravel(r[q])) / norms[q]
                               for m, r in zip(qs, reference) for q in QUANTITIES_FITTED])

    res = least_squares(resid, np.log(t0), method="trf", x_scale=1.0, diff_step=1e-6,
                        xtol=1e-10, ftol=1e-12, gtol=1e-10, max_nfev=200)
    th = np.exp(res.x)
    return Calibration(theta=dict(zip(FITTED, map(float, th))), cost=float(res.cost),
                       nfev=int(res.nfev), success=bool(res.success), message=res.message)
