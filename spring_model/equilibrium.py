"""Equilibrium of a spring network: the result record and the one entry point.

``solve_equilibrium(network, levels, params, solver=...)`` dispatches to
- ``trf``: the paper's method (``trf``), scipy's least squares;
- ``fast`` (default): the trust-region Newton method (``newton``) on the SciPy backend
  (``solvers.FastSolver``: CHOLMOD when scikit-sparse is installed, else SuperLU), or, for
  a sheet of LARGE_SHEET_MODULES modules or more without a workspace, on the PETSc backend
  on this process alone (``distributed``; result solver "petsc").
``mpirun -n N`` runs the PETSc backend over N ranks (``distributed.
solve_equilibrium_distributed``). Every path stops when max |dE/dx| <= gtol over the public
gauge's unknowns (``gauge``) and accepts the answer only if its reduced Hessian is
certified positive definite; otherwise ``ConvergenceError``.
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from . import physics
from .errors import ConvergenceError, InputError
from .gauge import apply_gauge, public_gauge_solve
from .layout import check_levels
from .network import Network, lattice_positions
from .params import Params, free_radius
from .trf import trf_minimise

SOLVERS = ("fast", "trf")
# From this size a cold "fast" solve takes the PETSc backend on one rank: where the two
# cost the same time, it needs ~40 % less memory (docs/performance.md).
LARGE_SHEET_MODULES = 300_000


@dataclass(frozen=True)
class EquilibriumResult:
    """Result of an equilibrium solve.

    x : (N, 2) node positions [mm]
    energy : [N mm]
    converged : always True for a returned result (failures raise ConvergenceError)
    in_regime : every internal spring >= r_min and every centre inside its own hexagon
    regime_messages : why not, when not
    iterations : Newton steps (fast) or TRF iterations (trf, its nfev)
    seconds : wall time of the solve alone [s]
    gradient_norm : max |dE/dx| over the unknowns [N]
    boundary_active : the strain-limiting boundary springs were on
    perimeter : outer membrane perimeter [mm]
    energy_history : energy after each accepted step (fast), for the monotonicity check
    saddle_escapes : negative-curvature steps the fast solver took out of saddles (each
        lowers the energy; the answer is still a certified minimum)
    """
    x: np.ndarray
    energy: float
    converged: bool
    in_regime: bool
    regime_messages: tuple
    iterations: int
    seconds: float
    gradient_norm: float
    solver: str
    boundary_active: bool
    perimeter: float
    energy_history: tuple = field(default=(), repr=False)
    saddle_escapes: int = 0


def lattice_guess(network: Network, levels, params: Params) -> np.ndarray:
    """Cold start: the undeformed lattice at the mean free radius r*(s) of the modules."""
    return lattice_positions(network, float(np.mean(free_radius(np.asarray(levels),
                                                                   params.module))))


# Pneumatic model: a node may enter the core's penalty contact by this fraction of the
# core radius and still count as held by a rigid core (0.4 mm at 20 mm: 40 N at 100 N/mm).
CORE_PENETRATION_MAX = 0.02


def check_regime(x: np.ndarray, network: Network, params: Params):
    """The model's regime: every centre inside its own hexagon, and (spring model, the
    paper's) internal springs never shorter than r_min (no rigid core is modelled) or
    (pneumatic model) no node deeper in the core than CORE_PENETRATION_MAX of its radius."""
    msgs = []
    X = np.ascontiguousarray(x, dtype=float).reshape(-1)
    per, cen = network.perimeter, network.centre
    dx = X[2 * per] - X[2 * cen][:, None]          # (M, 6) perimeter - centre
    dy = X[2 * per + 1] - X[2 * cen + 1][:, None]
    li = np.sqrt(dx * dx + dy * dy)
    mp = params.module
    if mp.pneumatic:
        deep = li < mp.core_radius * (1 - CORE_PENETRATION_MAX)
        if deep.any():
            m, j = np.argwhere(deep)[0]
            msgs.append(f"{int(deep.sum())} membrane nodes deeper than "
                        f"{CORE_PENETRATION_MAX:g} core radii in the core (e.g. module {m} "
                        f"sensor {j}: {li[m, j]:.3f} mm from the centre, core radius "
                        f"{mp.core_radius} mm)")
    short = (li < mp.r_min * (1 - 1e-9)) & (not mp.pneumatic)
    if short.any():
        m, j = np.argwhere(short)[0]
        msgs.append(f"{int(short.sum())} internal springs shorter than r_min = "
                    f"{params.module.r_min} mm (e.g. module {m} sensor {j}: {li[m, j]:.3f} mm)")
    nxt = np.r_[1:per.shape[1], 0]
    cross = dx * dy[:, nxt] - dy * dx[:, nxt]
    outside = (cross <= 0).any(axis=1)
    if outside.any():
        msgs.append(f"{int(outside.sum())} module centres outside their hexagon "
                    f"(e.g. module {int(np.flatnonzero(outside)[0])})")
    return not msgs, tuple(msgs)


def active_set_solve(network: Network, levels, params: Params, x, active: bool, solve_at):
    """Iterate the strain-limiting boundary's active set to consistency: on while the
    boundary would exceed its perimeter P, off once it goes slack. ``solve_at(sc, x)`` ->
    (x, E, iterations, g, history) at spring constants sc from x. Returns (x, E, iterations
    and g and history of the last pass, history, active, perimeter, sc); ConvergenceError
    when the set cycles."""
    P = params.boundary.max_perimeter
    seen = set()
    for _ in range(20):
        sc = physics.spring_constants(network, levels, params, boundary_active=active)
        x, E, iters, g, hist = solve_at(sc, x)
        per = physics.outer_perimeter(x, network)
        seen.add(active)
        want = P > 0 and (per > P if not active else
                          physics.spring_forces(x, network, sc)[network.boundary].sum() > 0)
        if want == active:
            break
        if want in seen:
            raise ConvergenceError(f"strain-limiting boundary cycles on/off at perimeter "
                                   f"{per:.4f} mm (max {P} mm)")
        active = want
    return x, E, iters, g, hist, active, per, sc


def large_sheet_path(network: Network, params: Params) -> bool:
    """True where a cold "fast" solve takes the distributed solver on one rank
    (``solve_equilibrium``): LARGE_SHEET_MODULES modules or more, no gas term, petsc4py with
    MUMPS installed (imported only then: it initialises MPI)."""
    if network.n_modules < LARGE_SHEET_MODULES or params.gas.fraction > 0 \
            or params.module.pneumatic:
        return False
    try:
        from mpi4py import MPI  # noqa: F401  (before petsc4py: it then shares MPI's state)
    except ImportError:
        return False
    from .petsc_linalg import available
    return available()


def solve_equilibrium(network: Network, levels, params: Params, x0=None, *,
                      solver: str = "fast", workspace=None,
                      boundary_active: bool | None = None) -> EquilibriumResult:
    """Equilibrium positions of ``network`` at module levels ``levels`` (M,) in [0, 1].

    x0 : (N, 2) start [mm]; default the lattice at the mean free radius. It is rotated
        about the anchor so that the anchor edge lies at 0 deg.
    workspace : a ``solvers.FastSolver`` for this network, reused across calls (warm
        solves: its kept factor preconditions and certifies). The Newton path is a function
        of (x0, levels, params) alone, so a workspace with any history returns the answer
        of a fresh one to the linear solves' tolerance, and the PETSc backend the same
        answer on any rank count.
    boundary_active : starting state of the strain-limiting boundary springs (default off);
        the active set is then iterated to consistency.
    A "fast" solve of a network of LARGE_SHEET_MODULES modules or more, without a workspace
    or a boundary_active start, runs the PETSc backend on this process alone if petsc4py
    with MUMPS is installed and the gas term is off (result solver "petsc").
    Raises ConvergenceError when no verified minimum is found; warns when not in regime.
    """
    from .solvers import FastSolver, LinearAlgebra
    if solver not in SOLVERS:
        raise InputError(f"solver {solver!r}: expected one of {', '.join(SOLVERS)}")
    if solver == "trf" and params.gas.fraction > 0:
        raise InputError(f"solver 'trf' with [gas] fraction = {params.gas.fraction:g}: the "
                         "paper's least-squares solver has no gas term; expected solver 'fast' "
                         "or fraction 0")
    if solver == "trf" and params.module.pneumatic:
        raise InputError("solver 'trf' with [module] model = 'pneumatic': the paper's "
                         "least-squares solver is for its spring model; expected solver "
                         "'fast' or model 'spring'")
    levels, x0 = _checked(network, levels, params, x0)
    if solver == "fast" and workspace is None and boundary_active is None \
            and large_sheet_path(network, params):
        from .distributed import self_comm
        return solve_equilibrium_distributed(network, levels, params, x0, comm=self_comm())
    P = params.boundary.max_perimeter
    active = bool(boundary_active) and P > 0
    if solver == "fast":
        if workspace is None:
            workspace = FastSolver(network)
        return _newton_solve(network, levels, params, x0, workspace, active, "fast")
    gtol, itmax = params.solver.gtol, params.solver.max_iterations
    t0 = time.perf_counter()
    msg = ""

    def solve_at(sc, x):
        nonlocal msg
        xt, iters, msg = trf_minimise(network, x, sc, gtol, itmax, params)
        x = apply_gauge(xt, network)
        return x, physics.energy(x, network, sc), iters, None, ()

    x, E, iters, g, hist, active, per, sc = active_set_solve(
        network, levels, params, apply_gauge(x0, network), active, solve_at)
    seconds = time.perf_counter() - t0
    g = physics.gradient(x, network, sc).reshape(-1)[physics.free_dofs(network)]
    gnorm = float(np.abs(g).max()) if len(g) else 0.0
    if gnorm > gtol:
        raise ConvergenceError(f"trf stopped with max |dE/dx| = {gnorm:.2e} N > gtol = "
                               f"{gtol:g} N ({msg})")
    H = physics.hessian(x, network, sc, physics.hessian_pattern(network))
    if LinearAlgebra().factor_spd(H) is None:
        raise ConvergenceError("trf stopped at a stationary point that is not a minimum: "
                               "the reduced Hessian is not positive definite (saddle)")
    return _result(network, params, x, E, iters, gnorm, "trf", active, per, hist, 0, seconds,
                   stacklevel=3)


def solve_equilibrium_distributed(network: Network, levels, params: Params, x0=None, *,
                                  workspace=None, comm=None) -> EquilibriumResult:
    """``solve_equilibrium`` on the PETSc backend over every rank of ``comm`` (default
    MPI.COMM_WORLD): a collective call; every rank returns the same result (solver
    "petsc"). ``workspace``: a ``distributed.DistributedSolver`` on ``comm``."""
    from .distributed import DistributedSolver, check_supported
    levels, x0 = _checked(network, levels, params, x0)
    check_supported(params)
    ws = DistributedSolver(network, comm) if workspace is None else workspace
    return _newton_solve(network, levels, params, x0, ws, False, "petsc")


def _checked(network: Network, levels, params: Params, x0):
    levels = check_levels(levels, network.n_modules)
    x0 = lattice_guess(network, levels, params) if x0 is None else np.asarray(x0, dtype=float)
    if x0.shape != (network.n_nodes, 2) or not np.isfinite(x0).all():
        raise InputError(f"x0 has shape {x0.shape} or non-finite values; expected finite "
                         f"({network.n_nodes}, 2)")
    return levels, x0


def _newton_solve(network, levels, params, x0, ws, active: bool, name: str):
    """The Newton backends' solve: the internal gauge's minimum for each boundary state of
    the active set, in the public gauge, with the public gauge's gradient checked."""
    if ws.network is not network:
        raise InputError("workspace was built for another network")
    gtol, itmax = params.solver.gtol, params.solver.max_iterations
    free_pub = physics.free_dofs(network)
    t0 = time.perf_counter()
    esc0 = ws.saddle_escapes

    def public_g(x, rot, gfull, sc):
        if gfull is None:
            return physics.gradient(x, network, sc).reshape(-1)[free_pub]
        return (gfull.reshape(-1, 2) @ rot.T).reshape(-1)[free_pub]

    def solve_at(sc, x):
        return public_gauge_solve(lambda xi, tol: ws.minimise(xi, sc, tol, itmax), network,
                                  x, ws.far, gtol, lambda x, rot, gf: public_g(x, rot, gf, sc))

    x, E, iters, g, hist, active, per, sc = active_set_solve(
        network, levels, params, apply_gauge(x0, network), active, solve_at)
    seconds = time.perf_counter() - t0
    gnorm = float(np.abs(g).max()) if len(g) else 0.0
    if gnorm > gtol:
        raise ConvergenceError(f"{name} stopped with max |dE/dx| = {gnorm:.2e} N > gtol = "
                               f"{gtol:g} N")
    return _result(network, params, x, E, iters, gnorm, name, active, per, hist,
                   ws.saddle_escapes - esc0, seconds)


def _result(network, params, x, E, iters, gnorm, name, active, per, hist, escapes, seconds,
            stacklevel=4):
    ok, msgs = check_regime(x, network, params)
    if not ok:
        warnings.warn("equilibrium outside the model's regime: " + "; ".join(msgs),
                      RuntimeWarning, stacklevel=stacklevel)
    x.setflags(write=False)
    return EquilibriumResult(x=x, energy=E, converged=True, in_regime=ok, regime_messages=msgs,
                             iterations=iters, seconds=seconds, gradient_norm=gnorm,
                             solver=name, boundary_active=active, perimeter=per,
                             energy_history=hist, saddle_escapes=escapes)
