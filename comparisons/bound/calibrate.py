"""Calibrate the spring model's free parameters to a reference on calibration configs only.

Equilibrium depends only on stiffness ratios, so k_membrane stays fixed (from the virtual
membrane pull); fitted: k_internal_min and k_internal_max, spring-model parameters only. A and
the sensor reading are never fitted (A would enter both sides' Eq. (1) and a fit removes the
compression term; issue 11): the Eq. (1) output is compared as a function of A instead
(``compare.output_error_by_A``). Residuals: each quantity's error divided by that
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
from spring_model.errors import ConvergenceError
from spring_model.solvers import FastSolver, lattice_guess, solve_equilibrium

from .configs import Config
from .quantities import fitted_quantities, spring_quantities

FITTED = ("k_internal_min", "k_internal_max")
# Contact forces are compared, not fitted: the spring model's are 3-8x the FEM's wherever
# neighbours differ (one stiff internal spring sets both the free radius and the squeeze
# stiffness), and fitting them traded the geometry away (withheld radius RMS 3.2 mm instead
# of 0.05 mm with the defaults; `foamsim compare` at commit be92faf). What users read
# (geometry, strain, membrane force, Eq. 1 output) is what the calibration serves.
QUANTITIES_FITTED = ("radius", "rel_position", "membrane_strain", "hoop_force")
GEOMETRIC = ("radius", "rel_position")   # normalised by the RMS inflation r - r_min
# Solves to EVAL_GTOL, far tighter than the parameter file's gtol (1e-5 N): the fit's
# derivatives are taken at these equilibria (implicitly, or by the cross-check's finite
# differences of relative step DIFF_STEP in log parameters, where a warm solve at gtol could
# return its start unchanged, a zero derivative). Clear of float64's floor: a stiff trial
# point in a fold stalled at 7.8e-9 N (2026-12-16; the solver aims at gtol / 2). 1e-7 N:
# positions to ~1e-7 mm.
EVAL_GTOL = 1e-7     # [N]
DIFF_STEP = 1e-4
IMPLICIT_EPS = 1e-5  # step of the implicit derivatives' central differences (no solves)
# A cold start on a symmetric lattice can land on a symmetric saddle whose negative curvature
# is too weak for the solver's escape (unequal_centre_high at k_i 1.06 / 21.8 N/mm: the soft
# ring buckles; 2026-12-16): then seeded starts perturbed by PERTURBATION_MM per coordinate
# are tried, and the configurations that needed one are reported.
PERTURBED_STARTS = 3
PERTURBATION_MM = 0.05


def with_theta(params: Params, theta) -> Params:
    kmin, kmax = theta
    return params.replace(module={"k_internal_min": float(kmin), "k_internal_max": float(kmax)})


class SpringEvaluator:
    """Spring-model quantities of many configurations, warm-started across parameter sets,
    solved to EVAL_GTOL. A failed warm solve is retried from the lattice with a fresh
    workspace, then from PERTURBED_STARTS seeded perturbed lattices; ``perturbed`` names the
    configurations that needed one."""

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
        self.active = [False] * len(configs)   # strain-limiting boundary at the last answer
        self._patterns = [None] * len(configs)  # reduced-Hessian patterns (jacobian)
        self._last = (None, None)               # (params, fitted quantities) of the last call
        self.perturbed: set = set()

    def _cold(self, i: int, lv, tight: Params):
        self.ws[i] = FastSolver(self.nets[i])
        try:
            return solve_equilibrium(self.nets[i], lv, tight, workspace=self.ws[i])
        except ConvergenceError as first:
            x0 = lattice_guess(self.nets[i], lv, tight)
            for seed in range(PERTURBED_STARTS):
                xp = x0 + np.random.default_rng(seed).normal(scale=PERTURBATION_MM,
                                                             size=x0.shape)
                self.ws[i] = FastSolver(self.nets[i])
                try:
                    r = solve_equilibrium(self.nets[i], lv, tight, x0=xp, workspace=self.ws[i])
                except ConvergenceError:
                    continue
                self.perturbed.add(self.configs[i].id)
                return r
            raise first

    def quantities(self, params: Params, fitted_only: bool = False) -> list[dict]:
        """Per configuration the ``spring_quantities`` at ``params`` (``fitted_only``: only
        QUANTITIES_FITTED, by ``fitted_quantities``)."""
        qfun = fitted_quantities if fitted_only else spring_quantities
        out = []
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            tight = params.replace(solver={"gtol": EVAL_GTOL})
            for i, c in enumerate(self.configs):
                lv = np.array(c.levels)
                try:
                    r = solve_equilibrium(self.nets[i], lv, tight, x0=self.x[i],
                                          workspace=self.ws[i])
                except ConvergenceError:
                    # a warm start can sit on the far side of a saddle of the new parameters:
                    # cold starts (class docstring), else raise
                    r = self._cold(i, lv, tight)
                self.x[i], self.active[i] = r.x, r.boundary_active
                out.append(qfun(r.x, self.nets[i], lv, params))
        self._last = (params, out) if fitted_only else (None, None)
        return out

    def jacobian(self, curves, eps: float = IMPLICIT_EPS,
                 forward=()) -> tuple[list[dict], list[list[dict]]]:
        """Fitted quantities at ``curves[0](0)`` and their derivatives along each parameter
        curve ``c(t) -> Params`` (t = 0 the current point), by implicit differentiation:
        at an equilibrium g(x, t) = 0 on the public gauge's free dofs, so dx/dt =
        -H^-1 dg/dt (H the reduced Hessian, certified positive definite by the solve; dg/dt
        by a central difference of the gradient at fixed x, linear in the stiffnesses), and
        dq/dt = (q(x + eps dx, c(eps)) - q(x - eps dx, c(-eps))) / (2 eps) (one-sided, from
        t = 0, for the curves indexed in ``forward``: a bound at t = 0). No equilibrium is
        solved for the derivatives (finite differences of solves needed 1 + n solves per
        configuration). Returns (quantities per configuration, [per configuration, per
        curve, the derivative dicts])."""
        from scipy.sparse.linalg import splu
        from spring_model import physics
        p0 = curves[0](0.0)
        qs = self._last[1] if self._last[0] == p0 else self.quantities(p0, fitted_only=True)
        ends = [(c(eps), p0 if k in forward else c(-eps), 1 if k in forward else 2)
                for k, c in enumerate(curves)]
        out = []
        for i, c in enumerate(self.configs):
            net, x, lv = self.nets[i], self.x[i], np.array(c.levels)
            act = self.active[i]
            gas = p0.gas.fraction > 0
            if self._patterns[i] is None or (self._patterns[i].gas_scatter is not None) != gas:
                self._patterns[i] = physics.hessian_pattern(net, gas=gas)
            pat = self._patterns[i]
            free = pat.free
            sc0 = physics.spring_constants(net, lv, p0, boundary_active=act)
            H = physics.hessian(x, net, sc0, pat)
            lu = splu(H.tocsc())
            per = []
            for hi, lo, n in ends:          # n: 2 central, 1 forward
                sp = physics.spring_constants(net, lv, hi, boundary_active=act)
                sm = physics.spring_constants(net, lv, lo, boundary_active=act)
                gp, gm = physics.gradient(x, net, sp), physics.gradient(x, net, sm)
                dgdt = (gp.reshape(-1)[free] - gm.reshape(-1)[free]) / (n * eps)
                dx = np.zeros(2 * net.n_nodes)
                dx[free] = -lu.solve(dgdt)
                dx = dx.reshape(-1, 2)
                qp = fitted_quantities(x + eps * dx, net, lv, hi, sc=sp)
                qm = fitted_quantities(x - (n - 1) * eps * dx, net, lv, lo, sc=sm)
                per.append({q: (qp[q] - qm[q]) / (n * eps) for q in qp})
            out.append(per)
        return qs, out


# A parameter is "not determined" by the calibration data when the cost stays within
# PROFILE_RISE of its value while the parameter moves by more than UNDETERMINED_FACTOR
# (the other parameters re-fitted; ``profile_factors``).
PROFILE_RISE = 0.01
UNDETERMINED_FACTOR = 2.0


def profile_factors(J, cost: float, rise: float = PROFILE_RISE) -> np.ndarray:
    """Per parameter (log space), the factor exp(d) by which it can move, the others re-fitted,
    before the cost 1/2 |r|^2 rises by ``rise`` x cost, from the Gauss-Newton model of the
    cost at the fit (G = J^T J): the profile of parameter i is 1/2 d^2 / (G^-1)_ii, so
    d = sqrt(2 rise cost (G^-1)_ii). A singular G (a direction the data do not see) gives inf.
    Local: exact for a quadratic cost, an estimate on a curved valley."""
    J = np.asarray(J, float)
    w, V = np.linalg.eigh(J.T @ J)
    keep = w > w.max() * 1e-14 if w.max() > 0 else np.zeros(len(w), bool)
    d2 = 2 * rise * cost * (V[:, keep] ** 2 / w[keep]).sum(axis=1)    # (G^-1)_ii on range(G)
    blind = (V[:, ~keep] ** 2).sum(axis=1) > 1e-12
    with np.errstate(over="ignore"):
        return np.where(blind, np.inf, np.exp(np.sqrt(d2)))


@dataclass(frozen=True)
class Calibration:
    theta: dict
    cost: float
    nfev: int
    success: bool
    message: str
    perturbed: tuple = ()      # configurations that needed a perturbed cold start
    # {name: factor} from ``profile_factors``; None where it is unbounded (no curvature of
    # the cost along the parameter, or a factor beyond float range): JSON has no infinity
    profile_factor: dict | None = None

    def undetermined(self) -> list:
        """The fitted parameters the calibration data do not determine (see PROFILE_RISE)."""
        return [k for k, f in (self.profile_factor or {}).items()
                if f is None or f > UNDETERMINED_FACTOR]


def calibrate(configs: list[Config], reference, params: Params, theta0=None,
              extra=(), jacobian: str = "implicit") -> Calibration:
    """Least-squares fit of (k_internal_min, k_internal_max) in log space.

    ``reference``: a list of per-config quantity dicts (QUANTITIES_FITTED), with
    k_internal_max >= k_internal_min enforced. ``extra``: further fitted
    parameters as (name, setter(params, value) -> params, initial value > 0), e.g. a spring-
    model extension's stiffness. Entries NaN in the reference (undefined there) are skipped.
    ``jacobian``: "implicit" (``SpringEvaluator.jacobian``, default) or "2-point" (finite
    differences of solves, relative step DIFF_STEP; ~3x the solves, kept as a cross-check).
    """
    ev = SpringEvaluator(configs, params)
    ref0 = reference
    masks = [{q: np.isfinite(np.ravel(r[q])) for q in QUANTITIES_FITTED} for r in ref0]
    norms = {q: float(np.sqrt(np.mean(np.concatenate(
        [np.ravel(r[q])[mk[q]] for r, mk in zip(ref0, masks)]) ** 2))) or 1.0
        for q in QUANTITIES_FITTED}
    grow = np.concatenate([np.ravel(r["radius"]) - params.module.r_min for r in ref0])
    for q in GEOMETRIC:
        norms[q] = float(np.sqrt(np.mean(grow ** 2))) or 1.0
    names = FITTED + tuple(e[0] for e in extra)
    t0 = np.array(list(theta0 if theta0 is not None else
                       [params.module.k_internal_min, params.module.k_internal_max])
                  + [e[2] for e in extra], dtype=float)
    # unknowns: log k_internal_min, log(k_internal_max / k_internal_min) >= 0 (k_i rises with
    # the level, paper Fig. 2e; the parameter file refuses the reverse), log of each extra
    def full(z):
        return np.concatenate([[np.exp(z[0]), np.exp(z[0] + z[1])], np.exp(z[2:])])

    def params_of(th):
        p = with_theta(params, th[:2])
        for (name, setter, _), v in zip(extra, th[2:]):
            p = setter(p, float(v))
        return p

    n_res = []

    def resid(z):
        th = full(z)
        try:
            qs = ev.quantities(params_of(th), fitted_only=True)
        except ConvergenceError:
            # no verified minimum at this trial point (e.g. a soft module buckles): an
            # infeasible step, which the trust region rejects; the accepted fit is checked
            # by the callers' own solves
            if not n_res:
                raise
            return np.full(n_res[0], 1e3)
        out = np.concatenate([((np.ravel(m[q]) - np.ravel(r[q])) / norms[q])[mk[q]]
                              for m, r, mk in zip(qs, ref0, masks) for q in QUANTITIES_FITTED])
        n_res[:] = [len(out)]
        return out

    def jac(z):
        # the residuals' derivatives in z by implicit differentiation (SpringEvaluator.
        # jacobian): the warm solves at z return at once (least_squares asks for the
        # Jacobian where it has just evaluated the residuals)
        eye = np.eye(len(z))
        curves = [lambda t, j=j: params_of(full(z + t * eye[j])) for j in range(len(z))]
        # z[1] = log(k_max / k_min) >= 0: one-sided at its bound
        _, d = ev.jacobian(curves, forward={1} if z[1] < IMPLICIT_EPS else ())
        cols = [np.concatenate([(np.ravel(per[j][q]) / norms[q])[mk[q]]
                                for per, mk in zip(d, masks) for q in QUANTITIES_FITTED])
                for j in range(len(z))]
        return np.column_stack(cols)

    z0 = np.concatenate([[np.log(t0[0]), max(np.log(t0[1] / t0[0]), 1e-6)], np.log(t0[2:])])
    lo = np.full(len(z0), -np.inf)
    lo[1] = 0.0
    res = least_squares(resid, z0, jac=jac if jacobian == "implicit" else "2-point",
                        bounds=(lo, np.inf), method="trf", x_scale=1.0,
                        diff_step=DIFF_STEP, xtol=1e-10, ftol=1e-12, gtol=1e-10, max_nfev=200)
    th = full(res.x)
    # the profile in (log k_min, log k_max, log extras): z -> that basis is linear
    T = np.eye(len(z0))
    T[1, 0] = 1.0                                    # log k_max = z0 + z1
    Jlog = res.jac @ np.linalg.inv(T)
    pf = profile_factors(Jlog, float(res.cost))
    return Calibration(theta=dict(zip(names, map(float, th))), cost=float(res.cost),
                       nfev=int(res.nfev), success=bool(res.success), message=res.message,
                       perturbed=tuple(sorted(ev.perturbed)),
                       profile_factor={k: float(f) if np.isfinite(f) else None
                                       for k, f in zip(names, pf)})
