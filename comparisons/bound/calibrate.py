"""Calibrate the reduced model's free parameters to a reference on calibration configs only.

Spring model: equilibrium depends only on stiffness ratios, so k_membrane stays fixed (from
the virtual membrane pull); fitted: k_internal_min and k_internal_max, with k_membrane <=
k_internal_min <= k_internal_max (paper Fig. 2e). Pneumatic model: the air sets an absolute
force scale, so the membrane's k_membrane and membrane_rest_length are fitted (the air
amount follows the hardware radius; ``params.air_amount``). Both by Nelder-Mead on cold
solves. A and the sensor reading are never fitted (A would enter both sides' Eq. (1) and a
fit removes the compression term): the Eq. (1) output is compared as a function of
A instead (``compare.output_error_by_A``). Residuals: each quantity's error divided by that
quantity's RMS over the reference, so strains and forces weigh alike; radius and sensor
positions (x, y relative to the centre) by the RMS of the radius growth r - r_min, so that
geometry counts by how far the modules inflate, not by their size. Eq. (1)'s two force
terms are fitted too: the stretch vector and the normal squeeze [N], each by its reference
RMS, every quantity with weight 1 (``FIT_WEIGHTS``). ``contact_force`` and
``internal_force`` are compared, not fitted.
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares, minimize

from spring_model.layout import parse_layout
from spring_model.network import network_for
from spring_model.params import Params
from spring_model.errors import ConvergenceError
from spring_model.solvers import FastSolver
from spring_model.equilibrium import lattice_guess, solve_equilibrium

from .configs import Config
from .quantities import fitted_quantities, spring_quantities

FITTED = ("k_internal_min", "k_internal_max")              # the spring model's
FITTED_BY_MODEL = {"spring": FITTED,
                   "pneumatic": ("k_membrane", "membrane_rest_length")}
# Geometry, membrane strain and force, and the two force terms of Eq. (1) that the sensor
# reads (stretch vector, normal squeeze); the radial contact and internal forces are compared
# only (the spring model has no counterpart of the FEM's contact patch pressure).
QUANTITIES_FITTED = ("radius", "rel_position", "membrane_strain", "hoop_force",
                     "stretch_force", "squeeze_force")
FIT_WEIGHTS = {q: 1.0 for q in QUANTITIES_FITTED}   # on top of each quantity's RMS
GEOMETRIC = ("radius", "rel_position")   # normalised by the RMS inflation r - r_min
# Solves to EVAL_GTOL, far tighter than the parameter file's gtol (1e-5 N): the fit's
# derivatives are taken at these equilibria (implicitly). Clear of float64's floor, which a
# stiff trial point meets near 1e-8 N (the solver aims at gtol / 2). 1e-7 N: positions to
# ~1e-7 mm.
EVAL_GTOL = 1e-7     # [N]
IMPLICIT_EPS = 1e-5  # step of the implicit derivatives' central differences (no solves)
# A cold start on a symmetric lattice can land on a symmetric saddle whose negative curvature
# is too weak for the solver's escape (unequal_centre_high at k_i 1.06 / 21.8 N/mm: the soft
# ring buckles): then seeded starts perturbed by PERTURBATION_MM per coordinate
# are tried, and the configurations that needed one are reported.
PERTURBED_STARTS = 3
PERTURBATION_MM = 0.05
# Multistability probe (``SpringEvaluator.other_states``): per configuration PROBE_SEEDS
# seeded starts at each perturbation scale; distinct states differ by > DISTINCT_MM in some
# spring length (near a bifurcation one state's solves scatter by ~0.03 mm along the soft
# mode: unequal_centre_high at the floor).
PROBE_SEEDS = 4
PROBE_SCALES_MM = (1.0, 3.0, 6.0)
PROBE_SHIFT_MM = 6.0
DISTINCT_MM = 0.1


def fitted_names(params: Params) -> tuple:
    """The parameters the calibration fits for the parameters' model."""
    return FITTED_BY_MODEL[params.module.model]


def with_theta(params: Params, theta) -> Params:
    """``params`` with the model's fitted parameters (``fitted_names`` order) set to theta."""
    names = fitted_names(params)
    return params.replace(module={n: float(v) for n, v in zip(names, theta)})


class SpringEvaluator:
    """Spring-model quantities of many configurations, solved to EVAL_GTOL, each solve cold:
    from the lattice with a fresh workspace, so the state is a function of the parameters
    (a warm start, or a kept workspace's factor, changes the Newton path and, where a
    configuration has several stable states, the state: random7_4 has two minima near one
    another). On the multistable configurations a fresh cold solve agrees to ~2e-8 mm with
    the FEM's own path (a 10-step ramp of the levels from the rest state). A cold solve that fails is retried
    from PERTURBED_STARTS seeded perturbed lattices; ``perturbed`` names the configurations
    that needed one."""

    def __init__(self, configs: list[Config], params: Params):
        self.configs = configs
        self.params = params
        self.nets, self.x = [], []
        for c in configs:
            lay = parse_layout(c.layout)
            net = network_for(lay, params, np.array(c.rest_levels()), sleeve=c.sleeve)
            self.nets.append(net)
            self.x.append(None)
        self.active = [False] * len(configs)   # strain-limiting boundary at the last answer
        self.energy = [None] * len(configs)    # [N mm] at the last answer
        self._patterns = [None] * len(configs)  # reduced-Hessian patterns (jacobian)
        self._last = (None, None)               # (params, fitted quantities) of the last call
        self.perturbed: set = set()

    def _fresh(self, i: int, lv, tight: Params, x0=None):
        """One solve of configuration i from x0 (default the lattice), fresh workspace."""
        return solve_equilibrium(self.nets[i], lv, tight, x0=x0,
                                 workspace=FastSolver(self.nets[i]))

    def _perturbed_lattices(self, i: int, lv, tight: Params, scale: float, seeds: int):
        x0 = lattice_guess(self.nets[i], lv, tight)
        return [x0 + np.random.default_rng(seed).normal(scale=scale, size=x0.shape)
                for seed in range(seeds)]

    def _cold(self, i: int, lv, tight: Params):
        try:
            return self._fresh(i, lv, tight)
        except ConvergenceError as first:
            for xp in self._perturbed_lattices(i, lv, tight, PERTURBATION_MM, PERTURBED_STARTS):
                try:
                    r = self._fresh(i, lv, tight, xp)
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
                r = self._cold(i, lv, tight)
                self.x[i], self.active[i], self.energy[i] = r.x, r.boundary_active, r.energy
                out.append(qfun(r.x, self.nets[i], lv, params))
        self._last = (params, out) if fitted_only else (None, None)
        return out

    def other_states(self, params: Params, seeds: int = PROBE_SEEDS,
                     scales=PROBE_SCALES_MM) -> dict:
        """Certified minima other than the one ``quantities`` returned at ``params`` (call it
        first), found from seeded perturbed lattices (normal, sd ``scales`` mm per
        coordinate) and from lattices with one module's centre node moved PROBE_SHIFT_MM
        (each module, 3 directions): {config id: {"energy": the used state's [N mm],
        "others": [{"energy", "max_spring_change_mm", "same_energy"}]}}, for the
        multistable configurations only. States
        are told apart by their spring lengths (blind to rigid motions), distinct where one
        differs by more than DISTINCT_MM; ``same_energy`` (to 1e-9 relative) marks a copy
        of a state under a symmetry of the configuration. A probe, not a proof: a state no
        start reaches is not seen."""
        from spring_model.physics import spring_geometry
        tight = params.replace(solver={"gtol": EVAL_GTOL})
        out = {}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            for i, c in enumerate(self.configs):
                net, lv = self.nets[i], np.array(c.levels)
                x0 = lattice_guess(net, lv, tight)
                found = [spring_geometry(self.x[i], net)[1]]
                others = []
                starts = [xp for sc_mm in scales
                          for xp in self._perturbed_lattices(i, lv, tight, sc_mm, seeds)]
                for m in net.centre:
                    for a in (0.0, 2 * np.pi / 3, 4 * np.pi / 3):
                        xs = x0.copy()
                        xs[m] += PROBE_SHIFT_MM * np.array([np.cos(a), np.sin(a)])
                        starts.append(xs)
                for xp in starts:
                    try:
                        r = self._fresh(i, lv, tight, xp)
                    except ConvergenceError:
                        continue
                    ln = spring_geometry(r.x, net)[1]
                    if min(np.abs(ln - f).max() for f in found) > DISTINCT_MM:
                        found.append(ln)
                        others.append({
                            "energy": float(r.energy),
                            "max_spring_change_mm": float(np.abs(ln - found[0]).max()),
                            "same_energy": bool(abs(r.energy - self.energy[i])
                                                <= 1e-9 * abs(self.energy[i]))})
                if others:
                    out[c.id] = {"energy": float(self.energy[i]), "others": others}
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
            mods = p0.gas.fraction > 0 or p0.module.pneumatic
            if self._patterns[i] is None or (
                    self._patterns[i].module_scatter is not None) != mods:
                self._patterns[i] = physics.hessian_pattern(net, modules=mods)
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
PROFILE_STEP = 1e-3      # central-difference step of the profile's Jacobian, log parameters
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
    at_floor: tuple = ()       # parameters the fit left at their lower bound
    at_cap: bool = False       # k_internal_max ended at K_INTERNAL_CAP
    seconds: float = 0.0       # wall time of the fit

    @classmethod
    def from_dict(cls, d: dict) -> "Calibration":
        """The inverse of ``dataclasses.asdict`` through JSON (tuples come back as lists)."""
        return cls(**{**d, "perturbed": tuple(d["perturbed"]), "at_floor": tuple(d["at_floor"])})

    def undetermined(self) -> list:
        """The fitted parameters the calibration data do not determine (see PROFILE_RISE);
        a parameter at its floor is set by the floor, not by the data (``at_floor``)."""
        return [k for k, f in (self.profile_factor or {}).items()
                if (f is None or f > UNDETERMINED_FACTOR) and k not in self.at_floor]


# Nelder-Mead in the log unknowns (``calibrate``): no derivatives, so a configuration passing
# through a bifurcation inside the fitted range (unequal_centre_high's smallest
# reduced-Hessian eigenvalue 2.6e-9 N/mm at 4.64 / 15.64 N/mm, where its implicit derivatives
# are 14-134x the finite differences) cannot stall the fit; a derivative-based fit (TRF)
# stops there as "converged" in the uniform fold (cost 24.03 against Nelder-Mead's 21.62).
NM_XATOL = 1e-5          # in log parameters: relative 1e-5
NM_FATOL = 1e-7          # in the cost 1/2 |r|^2 (costs here 0-30)
NM_STEP = 0.2            # initial simplex: +0.2 in each log unknown (x1.22)
NM_MAXFEV_PER_UNKNOWN = 200
AT_FLOOR_TOL = 1e-4      # a log unknown within this of its lower bound is at the floor
# k_internal_max above K_INTERNAL_CAP is an infeasible trial point: the internal springs are
# then rigid to 0.1 % of the membrane's compliance (k_m ~1.2 N/mm), and the link_contact fits
# crawl to 1.8e5 N/mm along a flat valley (170 s a fit) without it. A numerical limit,
# not a hardware fact: a fit that ends there is reported ``at_cap``.
K_INTERNAL_CAP = 1e3     # [N/mm]


def calibrate(configs: list[Config], reference, params: Params, theta0=None,
              extra=(), method: str = "nelder-mead") -> Calibration:
    """Fit of the model's parameters (``fitted_names``) in log space, minimising 1/2 |r|^2.

    ``reference``: a list of per-config quantity dicts (QUANTITIES_FITTED). Bounds:
    k_internal_max >= k_internal_min >= k_membrane (the floor; paper Fig. 2e measured the
    membrane's spring constant below the module's, and without it the fits ran towards
    near-mechanisms, k_internal_min 0.02-0.2 N/mm, where the cost is flat and the spring model
    bifurcates). ``extra``: further fitted parameters as (name, setter(params, value) ->
    params, initial value > 0), e.g. a spring-model extension's stiffness. Entries NaN in the
    reference (undefined there) are skipped. An extra may carry a fourth entry, its lower
    bound (> 0; e.g. a gas fraction the data would take to 0). ``method``: "nelder-mead"
    (default, see NM_*) or "trf" (least squares with the implicit Jacobian
    ``SpringEvaluator.jacobian``; fast where the equilibria are smooth in the parameters,
    kept as a cross-check). The profile factors come from central differences of the
    residual at the optimum either way.
    """
    if method not in ("nelder-mead", "trf"):
        raise ValueError(f"method {method!r}: expected 'nelder-mead' or 'trf'")
    t_start = time.perf_counter()
    ev = SpringEvaluator(configs, params)
    ref0 = reference
    masks = [{q: np.isfinite(np.ravel(r[q])) for q in QUANTITIES_FITTED} for r in ref0]
    norms = {q: float(np.sqrt(np.mean(np.concatenate(
        [np.ravel(r[q])[mk[q]] for r, mk in zip(ref0, masks)]) ** 2))) or 1.0
        for q in QUANTITIES_FITTED}
    grow = np.concatenate([np.ravel(r["radius"]) - params.module.r_min for r in ref0])
    for q in GEOMETRIC:
        norms[q] = float(np.sqrt(np.mean(grow ** 2))) or 1.0
    pneu = params.module.pneumatic
    base = fitted_names(params)
    names = base + tuple(e[0] for e in extra)
    t0 = np.array(list(theta0 if theta0 is not None else
                       [getattr(params.module, n) for n in base])
                  + [e[2] for e in extra], dtype=float)
    # unknowns: spring model: log k_internal_min >= log k_membrane, log(k_internal_max /
    # k_internal_min) >= 0 (k_i rises with the level, paper Fig. 2e; the parameter file
    # refuses the reverse); pneumatic: log k_membrane, log membrane_rest_length; log of each
    # extra
    def full(z):
        head = np.exp(z[:2]) if pneu else [np.exp(z[0]), np.exp(z[0] + z[1])]
        return np.concatenate([head, np.exp(z[2:])])

    def params_of(th):
        p = with_theta(params, th[:2])
        for e, v in zip(extra, th[2:]):
            p = e[1](p, float(v))
        return p

    n_res = []

    def resid(z):
        th = full(z)
        if th[0 if pneu else 1] > K_INTERNAL_CAP * (1 + 1e-12) and n_res:
            return np.full(n_res[0], 1e3)        # infeasible (K_INTERNAL_CAP)
        try:
            qs = ev.quantities(params_of(th), fitted_only=True)
        except ConvergenceError:
            # no verified minimum at this trial point (e.g. a soft module buckles): an
            # infeasible point, which both methods reject; the accepted fit is checked by
            # the callers' own solves
            if not n_res:
                raise
            return np.full(n_res[0], 1e3)
        out = np.concatenate([(FIT_WEIGHTS[q] * (np.ravel(m[q]) - np.ravel(r[q])) / norms[q])
                              [mk[q]]
                              for m, r, mk in zip(qs, ref0, masks) for q in QUANTITIES_FITTED])
        n_res[:] = [len(out)]
        return out

    def jac(z):
        # the residuals' derivatives in z by implicit differentiation (SpringEvaluator.
        # jacobian), at the equilibria of the last residual evaluation when it was at z
        eye = np.eye(len(z))
        curves = [lambda t, j=j: params_of(full(z + t * eye[j])) for j in range(len(z))]
        # z[1] = log(k_max / k_min) >= 0: one-sided at its bound
        _, d = ev.jacobian(curves, forward={1} if not pneu and z[1] < IMPLICIT_EPS else ())
        cols = [np.concatenate([(FIT_WEIGHTS[q] * np.ravel(per[j][q]) / norms[q])[mk[q]]
                                for per, mk in zip(d, masks) for q in QUANTITIES_FITTED])
                for j in range(len(z))]
        return np.column_stack(cols)

    lo = np.full(len(t0), -np.inf)
    if pneu:
        z0 = np.log(t0)
    else:
        floor = np.log(params.module.k_membrane)
        z0 = np.concatenate([[max(np.log(t0[0]), floor), max(np.log(t0[1] / t0[0]), 1e-6)],
                             np.log(t0[2:])])
        lo[0], lo[1] = floor, 0.0
    for k, e in enumerate(extra):
        if len(e) > 3:
            lo[2 + k] = np.log(e[3])
            z0[2 + k] = max(z0[2 + k], lo[2 + k])
    if method == "trf":
        res = least_squares(resid, z0, jac=jac, bounds=(lo, np.inf), method="trf",
                            x_scale=1.0, xtol=1e-10, ftol=1e-12, gtol=1e-10, max_nfev=200)
        z, cost, nfev, ok, msg = res.x, float(res.cost), int(res.nfev), bool(res.success), \
            res.message
    else:
        simplex = np.vstack([z0] + [z0 + NM_STEP * e for e in np.eye(len(z0))])
        res = minimize(lambda z: 0.5 * float(np.sum(resid(z) ** 2)), z0, method="Nelder-Mead",
                       bounds=[(b if np.isfinite(b) else None, None) for b in lo],
                       options={"xatol": NM_XATOL, "fatol": NM_FATOL,
                                "maxfev": NM_MAXFEV_PER_UNKNOWN * len(z0),
                                "initial_simplex": simplex})
        z, cost, nfev, ok, msg = res.x, float(res.fun), int(res.nfev), bool(res.success), \
            str(res.message)
    th = full(z)
    r = resid(z)
    # the profile's Jacobian by central differences of the (cold, so path-free) residual:
    # the implicit one is wrong next to a bifurcation (14-134x at unequal_centre_high), and
    # at the floor it gives profile factors ~1.00002
    # (one-sided where k_internal_max = k_internal_min: the parameter file refuses the reverse)
    cols = []
    for j, e in enumerate(np.eye(len(z))):
        if j == 1 and not pneu and z[1] < PROFILE_STEP:
            cols.append((resid(z + PROFILE_STEP * e) - r) / PROFILE_STEP)
        else:
            cols.append((resid(z + PROFILE_STEP * e) - resid(z - PROFILE_STEP * e))
                        / (2 * PROFILE_STEP))
    J = np.column_stack(cols)
    # the profile in (log k_min, log k_max, log extras): z -> that basis is linear
    T = np.eye(len(z0))
    if not pneu:
        T[1, 0] = 1.0                                # log k_max = z0 + z1
    pf = profile_factors(J @ np.linalg.inv(T), 0.5 * float(r @ r))
    at_floor = tuple(n for n, zi, b in zip(names, z, lo) if zi - b < AT_FLOOR_TOL)
    # z1 at 0 means k_max = k_min, not a floor of k_max
    at_floor = tuple(n for n in at_floor if n != "k_internal_max")
    at_cap = th[0 if pneu else 1] > K_INTERNAL_CAP * (1 - 1e-3)
    return Calibration(theta=dict(zip(names, map(float, th))), cost=cost, nfev=nfev,
                       success=ok, message=msg, perturbed=tuple(sorted(ev.perturbed)),
                       profile_factor={k: float(f) if np.isfinite(f) else None
                                       for k, f in zip(names, pf)},
                       at_floor=at_floor, at_cap=bool(at_cap),
                       seconds=time.perf_counter() - t_start)
