"""Equilibrium solvers: minimise E(x) over node positions with the anchor gauge fixed.

Two solvers, one contract (``solve_equilibrium``):
- ``trf``: the paper's method: ``scipy.optimize.least_squares`` (TRF) on residuals
  sqrt(k) (l - l0) with an explicit sparse CSR Jacobian, the anchor node removed from the
  unknowns and one extra residual holding the anchor edge at 0 deg.
- ``fast`` (default): trust-region Newton on the energy with the analytic sparse Hessian:
  Steihaug's truncated CG on the true Hessian, preconditioned by the last sparse Cholesky
  factor (CHOLMOD when scikit-sparse is installed, else SuperLU with the pivots' signs
  checked); Levenberg-Marquardt on a PSD model Hessian for cold starts.
Both stop when max |dE/dx| <= gtol over the unknowns, checked on the energy gradient after
the solve, and both accept the answer only if the reduced Hessian there is positive definite;
otherwise ``ConvergenceError``. ``trf`` checks it by a Cholesky factorisation at the answer.
``fast`` certifies it by pivot-checked factorisations (every pivot > 1e-10 of the largest):
of H(x*) itself (small networks; that factor is kept as the exact preconditioner) and of
M = H(x*) - T, T a sum of small per-spring PSD margin blocks (large networks: M's factor
alone, which proves H(x*) = M + T positive definite, and preconditions). The verified M then
certifies later answers x whose per-spring Hessian blocks exceed M's by PSD amounts, checked
spring by spring (H(x) = M + PSD): warm solves after small level steps need no new
factorisation. Where no margins fit, M = H(x*).
A stationary point that fails the certificate is searched for negative curvature (dense eigh
on small networks, LOBPCG preconditioned by the PSD model's factor on large ones); if found,
``fast`` steps along it (either sign, inside the strain trust region, the energy must fall)
and Newton goes on (``saddle_escapes`` in the result; at most ``max_escapes`` per solve).
Without negative curvature (a singular Hessian: a mechanism) or out of escapes, it raises.
Every matrix handed to the factorisation has the workspace's fixed sparsity pattern (CHOLMOD's
numeric factorisation assumes the analysed pattern; see ``LinearAlgebra.factor_spd``).
``FastSolver(network, backend="amg")`` (opt-in; petsc4py with MUMPS) keeps the same logic with
memory O(nnz): the preconditioner is one algebraic-multigrid V-cycle and every certificate is
the inertia of a MUMPS LDL^T whose factor is discarded as it is made (``petsc_linalg``).
Large sheets: a ``fast`` solve of LARGE_SHEET_MODULES modules or more without a workspace runs
the distributed solver on this process alone (``distributed``: the same logic on PETSc
objects, CG with a GAMG V-cycle, the MUMPS-inertia certificate) when petsc4py with MUMPS is
installed and the gas term is off; its result says solver "petsc".
"""
from __future__ import annotations

import copy
import math
import time
import warnings
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.optimize import least_squares

from . import physics
from .errors import ConvergenceError, InputError
from .layout import check_levels
from .network import LINK, Network, lattice_positions
from .params import Params, free_radius

try:  # CHOLMOD: several times faster than SuperLU on large sheets; optional.
    from sksparse.cholmod import CholmodNotPositiveDefiniteError, analyze as _cholmod_analyze
    HAVE_CHOLMOD = True
except ImportError:  # pragma: no cover - exercised where scikit-sparse is absent
    HAVE_CHOLMOD = False

SOLVERS = ("fast", "trf")
# From this size a cold "fast" solve takes the distributed solver on one rank (module
# docstring): where the two cost the same time, the distributed one ~40 % less memory.
# Cold, seeded random levels, CHOLMOD vs distributed, 2026-12-17 (docs/performance.md):
# 1e4 1.5 vs 2.6 s, 3e4 6.9 vs 8.4 s, 1e5 25.8 vs 29.6 s (1.88 vs 1.24 GB),
# 3e5 106 vs 108 s (5.65 vs 3.51 GB); 1e6 ~19 GB with CHOLMOD, 11.2 GB distributed.
LARGE_SHEET_MODULES = 300_000
# Certificate margins (see FastSolver._margins): the kept factor is of M = H - T, T a sum of
# per-spring PSD blocks, so it certifies every later Hessian whose spring blocks exceed M's
# (in the PSD order). Uniform part, as fractions of each spring's stiffness: on the bent 209
# sheet H - T stays positive definite up to a transverse fraction ~0.012, and a warm solve
# after +-0.01 level steps changes blocks by up to ~0.007 k transversally; on 10^4-module
# random sheets an axial 0.1 already breaks it, so large networks start without it.
MARGIN_AXIAL = 0.1
MARGIN_TRANSVERSE = 0.01
MARGIN_UNIFORM_MAX_DOFS = 20000
# Targeted margins, when the uniform ones are off or do not fit (H - T not positive definite):
# MARGIN_GAMMA x (|D_e| + 0.1 |D_e|_2 I), D_e the change of spring e's block since the
# previous certified answer (the drift of one warm step), else over the last Newton step.
MARGIN_GAMMA = 2.0
# ... on top of a floor k_e (1e-5 I + (1e-3 - 1e-5) n n^T): on a 10^4-module sheet the last
# Newton step changes some springs that the previous one left alone
MARGIN_FLOOR_AXIAL = 1e-3
MARGIN_FLOOR_TRANSVERSE = 1e-5
# Near the end of a solve preconditioned by a PSD-model factor (cold starts), refresh it by a
# certificate factor once max|g| <= REFRESH_GTOL x gtol and the last CG took at least
# REFRESH_CG iterations: the last steps then take few CG iterations, and its margins (the
# last step's block change x REFRESH_GAMMA x the gradient's reduction, a prediction of the
# remaining steps' changes) let it certify the answer without another factorisation.
REFRESH_GTOL = 1e3   # 1e4 (two steps before the end) left the answer uncovered at 1e5 modules
REFRESH_CG = 8
REFRESH_GAMMA = 10.0
# Cholesky backends, large sheets: a Newton step whose CG took this many iterations gets a
# fresh factor for the next, about half what a factorisation costs in CG iterations. That
# cost grows with the sheet (measured ~14 at 1e5 modules, ~20 at 3e5): 8 up to
# REFACTOR_CG_DOFS unknowns, REFACTOR_CG_LARGE above. `foamsim bench`, cold, one session:
# 1e5 modules 35.4 -> 30.3 s, 1e4 1.76 -> 1.64 s, 3e5 111 s both (with 8 there: 125 s).
REFACTOR_CG = 8
REFACTOR_CG_LARGE = 12
REFACTOR_CG_DOFS = 1_500_000
REFRESH_MIN_DOFS = 20000   # below, CG iterations are cheap: the last factorisation certifies
NESDIS_MIN_DOFS = 200000
# Saddle escape (FastSolver._escape): a stationary point whose Hessian is not certified is
# searched for a direction of negative curvature (dense eigh up to ESCAPE_DENSE_MAX dofs,
# else LOBPCG preconditioned by the PSD model's factor); a Rayleigh quotient below
# ESCAPE_CURVATURE x the largest diagonal entry of H counts as negative (a singular mode, a
# mechanism, stays at round-off, ~1e-12 of it); at most MAX_ESCAPES per solve.
MAX_ESCAPES = 10
ESCAPE_DENSE_MAX = 1500
ESCAPE_CURVATURE = -1e-9
ESCAPE_LOBPCG_ITERATIONS = 80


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


def apply_gauge(x: np.ndarray, network: Network) -> np.ndarray:
    """Rotate x about the anchor so that the anchor edge points along +x (energy unchanged)."""
    return _rotate_to_axis(x, network.anchor, network.anchor_edge_node)


def _rotate_to_axis(x: np.ndarray, a: int, s: int, with_rotation: bool = False):
    d = x[s] - x[a]
    th = math.atan2(d[1], d[0])
    if th == 0.0:
        return (x.copy(), np.eye(2)) if with_rotation else x.copy()
    c, si = math.cos(-th), math.sin(-th)
    rot = np.array([[c, -si], [si, c]])
    xa, ya = float(x[a, 0]), float(x[a, 1])
    dx, dy = x[:, 0] - xa, x[:, 1] - ya
    y = np.empty_like(x, dtype=float)
    y[:, 0] = c * dx - si * dy + xa
    y[:, 1] = si * dx + c * dy + ya
    y[s, 1] = y[a, 1]  # exact, not to round-off
    return (y, rot) if with_rotation else y


def check_regime(x: np.ndarray, network: Network, params: Params):
    """The paper's regime: internal springs never shorter than r_min (no rigid core is
    modelled) and every centre inside its own hexagon."""
    msgs = []
    X = np.ascontiguousarray(x, dtype=float).reshape(-1)
    per, cen = network.perimeter, network.centre
    dx = X[2 * per] - X[2 * cen][:, None]          # (M, 6) perimeter - centre
    dy = X[2 * per + 1] - X[2 * cen + 1][:, None]
    li = np.sqrt(dx * dx + dy * dy)
    short = li < params.module.r_min * (1 - 1e-9)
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


def _pivots_positive(d) -> bool:
    """Every pivot > 1e-10 of the largest (condition < 1e10). A zero mode (a mechanism such
    as a single-node hinge) leaves a pivot at the solve's round-off, ~1e-12 of the largest;
    the softest physical mode of the 209 sheet is ~1e-4 of it."""
    return bool(len(d) == 0 or d.min() > 1e-10 * np.abs(d).max())


class _Factor:
    """What a factorisation gives the solver: ``solve`` (the preconditioner, for CG) and
    ``solve_exact`` (a linear solve, for Levenberg-Marquardt steps): both the factor's
    solve for a Cholesky factor; one AMG V-cycle and a CG with it for ``amg``.
    ``None`` from ``factor_spd`` means not positive definite."""

    def __init__(self, solve, solve_exact=None):
        self.solve = solve
        self.solve_exact = solve_exact or solve


BACKENDS = ("cholmod", "superlu", "amg")
AMG_EXACT_RTOL = 1e-10   # relative residual of the ``amg`` backend's LM solves
AMG_EXACT_MAXITER = 500
AMG_CG_MAXITER = 300     # Steihaug iterations per Newton step with the V-cycle


class LinearAlgebra:
    """Sparse Cholesky for one sparsity pattern (symbolic analysis done once). Each call
    returns a new numeric factor (CHOLMOD's in-place refactorisation measured slower here);
    callers drop the old factor first so that one is alive at a time.

    ``amg`` (petsc4py with MUMPS; ``petsc_linalg``): memory O(nnz) instead of the Cholesky
    factor's fill. Positive definiteness is decided by the inertia of a MUMPS LDL^T whose
    factor is discarded as it is made, and the "factor" is an algebraic-multigrid
    preconditioner; ``near_null`` (F, 3): the rigid motions over the unknowns."""

    def __init__(self, backend: str | None = None, near_null: np.ndarray | None = None):
        self.backend = backend or ("cholmod" if HAVE_CHOLMOD else "superlu")
        if self.backend not in BACKENDS:
            raise InputError(f"backend {self.backend!r}: expected one of {', '.join(BACKENDS)}")
        if self.backend == "cholmod" and not HAVE_CHOLMOD:
            raise InputError("backend cholmod: scikit-sparse is not installed")
        if self.backend == "amg":
            from . import petsc_linalg
            petsc_linalg.require_petsc()          # a clear error now, not at the first solve
            if near_null is None:
                raise InputError("backend amg: near_null (the rigid motions) is required")
        self._near_null = near_null
        self._symbolic = None
        self._pattern = None   # (indptr, indices) of the analysed matrix

    def factor_spd(self, H: sp.csc_matrix, certify: bool = True):
        """A factor of H if H is positive definite, else None. ``certify=False``: H is
        known to be positive definite up to round-off (a shifted PSD model) and only a
        preconditioner is wanted; the Cholesky backends check it anyway (it is free)."""
        if self.backend == "amg":
            return self._amg(H, certify)
        if self.backend == "cholmod":
            if self._symbolic is not None and not (
                    H.indices is self._pattern[1] or (
                        np.array_equal(H.indptr, self._pattern[0])
                        and np.array_equal(H.indices, self._pattern[1]))):
                # CHOLMOD's numeric factorisation assumes the analysed pattern: entries
                # outside it are not factorised (a wrong factor, or a wrong "not positive
                # definite"), so another pattern is analysed afresh
                self._symbolic = None
            if self._symbolic is None:
                # nested dissection beats AMD's fill (and so factor and solve times) on
                # large sheets (-23 % at 3e5 dofs); its analysis costs ~1 s per 1e5 dofs
                order = "nesdis" if H.shape[0] > NESDIS_MIN_DOFS else "default"
                self._symbolic = _cholmod_analyze(H, ordering_method=order)
                self._pattern = (H.indptr, H.indices)
            try:
                f = self._symbolic.cholesky(H)
            except CholmodNotPositiveDefiniteError:
                return None
            # CHOLMOD's simplicial mode computes LDL^T and does not fail on an indefinite
            # matrix: positive definite iff every pivot of D is > 0 (Sylvester).
            if not _pivots_positive(f.D()):
                return None
            return _Factor(f.solve_A)
        # SuperLU without row pivoting on a symmetric ordering: P H P^T = L U with
        # U = D L^T, so H is positive definite iff every pivot (diag of U) is > 0.
        try:
            lu = spla.splu(H, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                           options={"SymmetricMode": True})
        except RuntimeError:  # exactly singular
            return None
        if not np.array_equal(lu.perm_r, lu.perm_c) or not _pivots_positive(lu.U.diagonal()):
            return None
        return _Factor(lu.solve)

    def _amg(self, H: sp.csc_matrix, certify: bool):
        """The certificate now; the V-cycle's setup (~10 s at 1e5 modules) on first use:
        a certificate's matrix M is kept as the preconditioner of what follows, and the
        last certificate of the last solve is never applied."""
        from . import petsc_linalg
        if certify and not petsc_linalg.positive_definite(H):
            return None
        amg = []

        def vcycle(r):
            if not amg:
                amg.append(petsc_linalg.AmgPreconditioner(H, self._near_null))
            return amg[0].apply(r)

        def exact(b):
            """Preconditioned CG on H with the V-cycle, to AMG_EXACT_RTOL."""
            x = np.zeros_like(b)
            r = b.copy()
            z = vcycle(r)
            d, rz, bn = z, r @ z, math.sqrt(b @ b)
            for _ in range(AMG_EXACT_MAXITER):
                if math.sqrt(r @ r) <= AMG_EXACT_RTOL * bn:
                    return x
                Hd = physics.sym_matvec(H, d)
                dHd = d @ Hd
                if not dHd > 0:      # H, taken as positive definite, is not: never a guess
                    raise ConvergenceError("amg: the matrix of a Levenberg-Marquardt step is "
                                           f"not positive definite (d.H.d = {dHd:.3g})")
                alpha = rz / dHd
                x = x + alpha * d
                r = r - alpha * Hd
                z = vcycle(r)
                rz, rz_old = r @ z, rz
                d = z + (rz / rz_old) * d
            raise ConvergenceError(f"amg: the CG of a Levenberg-Marquardt step did not reach "
                                   f"rtol {AMG_EXACT_RTOL:g} in {AMG_EXACT_MAXITER} iterations")
        return _Factor(vcycle, exact)


def _rigid_motions(ref: np.ndarray, anchor: int) -> np.ndarray:
    """(2 N, 3): x and y translation and the rotation about the anchor at positions ref,
    over all dofs (the AMG backend's near null space, once restricted to the unknowns)."""
    rel = ref - ref[anchor]
    rigid = np.zeros((2 * len(ref), 3))
    rigid[0::2, 0] = rigid[1::2, 1] = 1.0
    rigid[0::2, 2], rigid[1::2, 2] = -rel[:, 1], rel[:, 0]
    return rigid


class FastSolver:
    """Newton solver workspace for one network: the Hessian pattern and the symbolic
    factorisation are built once and reused for every solve (warm starts, time steps).

    Internal gauge: the anchor node is pinned and the *far* node (the node farthest from it)
    is held on the anchor's x axis. Locking rotation with a short edge at one corner of a
    large sheet would make the rotation about the anchor a spurious near-null mode of the
    reduced Hessian (eigenvalue ~ k r^2 / (N L^2)), which Newton resolves only in several
    steps; the long chord removes it. The energy is invariant under rigid motions, so the
    answer is then rotated into the public gauge (anchor edge at 0 deg) exactly.

    Adaptive state: what carries over from one solve to the next (``adaptive_state()``):
    - ``factor``: the last numeric factorisation, the preconditioner of the next solve's CG
      steps; with ``_cert_blocks`` (the spring blocks of the verified matrix M it factorises)
      it certifies a later answer without a new factorisation when every block exceeds M's.
    - ``_answer_blocks``: the blocks at the last certified answer; the targeted margins of
      the next certificate are the drift from them.
    - ``margin`` and ``gamma``: the scales of the uniform and targeted certificate margins.
      They start at 1 and MARGIN_GAMMA and shrink (margin / 4, gamma / 2) each time a margin
      kind fails to factorise, for the rest of the workspace's life.
    - counters (``factorisations``, ``certified_by_kept_factor``, ``cg_iterations``,
      ``saddle_escapes``): statistics only.
    None of it changes which equilibrium is accepted: every answer meets gtol on the energy
    gradient and is certified a minimum. It changes the path (preconditioner, which
    factorisations happen), so two workspaces with different histories return answers that
    agree to the solver tolerance, not bit for bit. ``reset()`` returns the workspace to its
    fresh state; a reset workspace gives bit-for-bit the answer of a new one.
    """

    def __init__(self, network: Network, backend: str | None = None, max_strain: float = 0.5,
                 max_escapes: int = MAX_ESCAPES):
        self.network = network
        self.max_strain = max_strain
        self.max_escapes = max_escapes
        a = network.anchor
        ref = lattice_positions(network, 1.0)
        self.far = int(np.argmax(np.linalg.norm(ref - ref[a], axis=1)))
        fixed = np.zeros(2 * network.n_nodes, dtype=bool)
        fixed[[2 * a, 2 * a + 1, 2 * self.far + 1]] = True
        self._free = np.flatnonzero(~fixed)
        self.backend = backend
        self._near_null = _rigid_motions(ref, a)[self._free] if backend == "amg" else None
        self._set_pattern(gas=False)
        self.two_factors = self.pattern.size <= MARGIN_UNIFORM_MAX_DOFS
        self._gas_on = False    # the spring constants of the current solve have a gas term
        self.reset()
        self._capped = network.kind != LINK
        # a view, not a copy, when every spring is capped (0.4 kB per module)
        self._cap_ends = (self.pattern.ends if self._capped.all()
                          else self.pattern.ends[:, self._capped])

    def _set_pattern(self, gas: bool) -> None:
        self.pattern = physics.hessian_pattern(self.network, self._free, gas=gas)
        pat = self.pattern     # data slot of every diagonal entry (each column has one)
        cols = np.repeat(np.arange(pat.size), np.diff(pat.indptr))
        self._diag = np.flatnonzero(pat.indices == cols)
        assert len(self._diag) == pat.size

    def _use_gas(self, gas: bool) -> None:
        """A solve with a gas term needs every perimeter pair in the pattern: the first one
        rebuilds the pattern (and so forgets the adaptive state and the symbolic analysis);
        the pattern stays (a superset serves spring-only solves too). With gas the kept
        factor never certifies (its check is per spring block): every answer is certified
        by a pivot-checked factorisation of its own Hessian."""
        if gas and self.pattern.gas_scatter is None:
            self._set_pattern(gas=True)
            self.reset()
        self._gas_on = gas

    def reset(self) -> None:
        """Forget every adaptive state (class docstring): the next solve behaves as in a new
        workspace (the pattern and the symbolic analysis are rebuilt on first use)."""
        self.linalg = LinearAlgebra(self.backend, self._near_null)
        self.factor = None  # last Cholesky factor: the preconditioner of the next solve
        # Per-spring Hessian blocks (3 S,) of the matrix M that ``factor`` factorises, when
        # M was verified positive definite (every pivot checked); None for a PSD-model factor.
        self._cert_blocks = None
        # scales of the certificate margins' uniform and targeted parts (shrink on failure)
        self.margin = 1.0 if self.two_factors else 0.0
        self.gamma = MARGIN_GAMMA
        self._answer_blocks = None  # blocks at the last certified answer
        self.factorisations = 0  # numeric factorisations so far (for the benchmark)
        self.certified_by_kept_factor = 0  # answers certified without a new factorisation
        self.cg_iterations = 0
        self.saddle_escapes = 0  # negative-curvature steps out of saddles so far

    def adaptive_state(self) -> dict:
        """The state that carries over to the next solve (class docstring), as numbers."""
        return {"has_factor": self.factor is not None,
                "factor_certifies": self._cert_blocks is not None,
                "has_answer_blocks": self._answer_blocks is not None,
                "margin": self.margin, "gamma": self.gamma,
                "factorisations": self.factorisations,
                "certified_by_kept_factor": self.certified_by_kept_factor}

    def _strain_ratio(self, l, p) -> float:
        """max over springs of |change of the spring vector| / length, for a step p."""
        dd = self._spring_change(p)
        return float((np.sqrt(np.einsum("ij,ij->i", dd, dd)) / l[self._capped]).max())

    def _within(self, l, p, delta: float, lmin: float | None = None) -> bool:
        """strain(p) <= delta, with a cheap sufficient test first: |dd| <= 2 sqrt(2) max|p|
        (lmin: the shortest capped spring, if known)."""
        if lmin is None:
            lmin = float(l[self._capped].min())
        if 2 * math.sqrt(2) * float(np.abs(p).max()) <= delta * lmin:
            return True
        return self._strain_ratio(l, p) <= delta

    def _step_within_cap(self, l, p) -> bool:
        """No spring vector changes by more than max_strain of its length l (S,)."""
        return self._within(l, p, self.max_strain)

    def to_internal(self, x):
        """Rotate x about the anchor so that the chord anchor -> far node lies along +x."""
        return _rotate_to_axis(x, self.network.anchor, self.far)

    def minimise(self, x0, sc: physics.SpringConstants, gtol: float, max_iterations: int):
        """Trust-region Newton on the energy.

        With a preconditioner at hand (the last Cholesky factor, kept across solves: warm
        solves rarely refactorise), each step is Steihaug's truncated preconditioned CG on the
        true Hessian inside a trust region measured in spring strain (the largest change of
        any spring vector relative to its length, at most ``max_strain``, so a cold start
        cannot fold the network and large rigid-like motions stay cheap): it returns the
        Newton step when that lies inside, and follows negative curvature (a snap-through,
        compressed springs) to the boundary otherwise. Without one (a cold start), or after
        repeated rejections, the step is Levenberg-Marquardt on the PSD model Hessian
        (transverse stiffness of compressed springs clamped at 0), whose factor then becomes
        the preconditioner; a CG that stalls, or on large sheets one that costs about half a
        factorisation (``REFACTOR_CG``), refreshes it (by H itself when positive definite).
        The answer is accepted only when its reduced Hessian is certified positive definite
        (``_certify``): by the kept
        verified matrix M (H = M + PSD, checked spring by spring) or by a new pivot-checked
        factorisation at the answer, which is then kept as certificate and preconditioner.
        A stationary point that is not certified is left along negative curvature when there
        is some (``_escape``, at most ``max_escapes`` times), else refused."""
        self._use_gas(sc.gas is not None)
        net, pat = self.network, self.pattern
        free = pat.free
        x = x0.copy()
        st = physics.evaluate_state(x, net, sc, pat)
        E, g, l = st.E, st.g, st.l
        prev_blocks = None
        gprev = last_cg = 0
        refreshed = False
        history = [E]
        lam = 0.0
        delta = self.max_strain
        stale = False
        escapes = 0
        eps = np.finfo(float).eps
        for it in range(max_iterations + 1):
            gnorm = float(np.abs(g).max()) if len(g) else 0.0
            if gnorm <= gtol:
                if self._certify(st, sc, prev_blocks):
                    return x, E, it, st.gfull, tuple(history)
                # Not certified: a saddle (escape along negative curvature and go on), or a
                # singular Hessian (a mechanism), or out of escapes: an error.
                esc = (self._escape(x, st, sc, delta=self.max_strain)
                       if escapes < self.max_escapes and it < max_iterations else None)
                if esc is None:
                    more = (f" (still a saddle after {escapes} escapes, the cap)"
                            if escapes >= self.max_escapes > 0 else
                            f" ({escapes} saddle escapes before)" if escapes else "")
                    raise ConvergenceError(
                        f"stationary point after {it} Newton steps (max |dE/dx| = {gnorm:.2e} N) "
                        "is not a minimum: the reduced Hessian is not positive definite (a saddle, or "
                        "a floppy mechanism such as a module held by a single shared node)" + more)
                escapes += 1
                self.saddle_escapes += 1
                prev_blocks, gprev = st.blocks, gnorm
                x, st = esc
                E, g, l = st.E, st.g, st.l
                history.append(E)
                lam, delta, stale, refreshed = 0.0, self.max_strain, False, False
                continue
            if it == max_iterations:
                break
            if stale:       # the CG stalled last step: a fresh preconditioner, true H if PD
                self._factor_true(st, sc)
                stale = False
            elif (pat.size > REFRESH_MIN_DOFS and self.backend != "amg" and lam == 0.0
                  and self.factor is not None and gnorm > REFRESH_GTOL * gtol
                  and last_cg >= (REFACTOR_CG if pat.size <= REFACTOR_CG_DOFS
                                  else REFACTOR_CG_LARGE)):
                # large sheets, Cholesky: the last CG took about half what a factorisation
                # costs. H itself when positive definite (then Newton steps take 1-5 CG
                # iterations; the PSD model would take ~10), else the PSD model.
                # held by self.factor only (one factor alive at a time; a local name would
                # keep it beside the certificate's: +0.7 GB at 1e5 modules)
                self.factor = self._cert_blocks = None
                self.factor = self._factor(st.H)
                if self.factor is not None:
                    self._cert_blocks = st.blocks
                else:
                    self.factor = self._psd_model_factor(x, sc)
                last_cg = 0
            elif (not refreshed and pat.size > REFRESH_MIN_DOFS and self.factor is not None
                  and self._cert_blocks is None
                  and lam == 0.0 and prev_blocks is not None and last_cg >= REFRESH_CG
                  and gnorm <= REFRESH_GTOL * gtol):
                # a PSD-model preconditioner near the end: refresh it by a certificate
                refreshed = True
                shrink = min(1.0, REFRESH_GAMMA * gnorm / gprev)
                if not self._factor_true(st, sc, (st.blocks - prev_blocks) * shrink,
                                         uniform=False, fallback=False):
                    # H - T is not positive definite (H near a saddle, or the margins too
                    # big): keep following the trust-region CG, which can leave a saddle
                    # along negative curvature, on a fresh PSD model
                    # (slightly shifted: it is a preconditioner only, never a certificate)
                    self.factor = self._psd_model_factor(x, sc)
            H = st.H
            scale = None   # of the LM damping, when needed
            Hc = None
            for _ in range(80):
                tr_step, on_boundary = False, False
                if lam == 0.0 and self.factor is not None:
                    c0 = self.cg_iterations
                    p, status = self._steihaug(H, g, l, delta, rtol=self._cg_rtol(g, gnorm, gtol))
                    last_cg = self.cg_iterations - c0
                    tr_step, on_boundary = True, status == "boundary"
                    stale = status == "no convergence"
                else:
                    if Hc is None:
                        Hc = physics.hessian(x, net, sc, pat, psd=True)
                        scale = float(np.abs(H.diagonal()).mean()) or 1.0
                    self.factor = self._cert_blocks = None      # one factor alive at a time
                    # held by self.factor only: a local name would keep it alive beside
                    # the certificate's new factor (two factors: +0.8 GB at 1e5 modules)
                    self.factor = self._factor(self._shifted(Hc, (lam + 1e-12) * scale),
                                               certify=False)
                    if self.factor is None:
                        lam = max(4 * lam, 1e-8)
                        continue
                    p = -self.factor.solve_exact(g)
                    if not self._step_within_cap(l, p):
                        lam = max(4 * lam, 1e-6)
                        continue
                pred = -(g @ p + 0.5 * p @ physics.sym_matvec(H, p))   # model decrease, > 0
                y = x.reshape(-1).copy()
                y[free] += p
                y = y.reshape(-1, 2)
                sy = physics.evaluate_state(y, net, sc, pat)
                Ey = sy.E
                noise = 1e3 * eps * abs(E)   # summation round-off of E over many springs
                if pred <= noise or abs(E - Ey) <= noise:
                    # Energy differences are round-off here (the last steps, or E ~ 1e7 on
                    # big sheets): accept if E does not rise beyond it and the gradient shrinks.
                    if Ey <= E + noise and np.abs(sy.g).max() < gnorm:
                        break
                    rho = -1.0
                else:
                    rho = (E - Ey) / pred
                if rho > 1e-4:
                    if tr_step:
                        if rho > 0.75 and on_boundary:
                            delta = min(2 * delta, self.max_strain)
                        elif rho < 0.25:
                            delta *= 0.25
                    else:
                        lam = 0.0 if rho > 0.75 and lam < 1e-6 else (
                            lam / 4 if rho > 0.75 else lam)
                    break
                if tr_step:
                    delta = 0.25 * self._strain_ratio(l, p)
                    if delta < 1e-12:             # the trust region collapsed: damped model
                        lam, delta = 1e-6, self.max_strain
                else:
                    lam = max(4 * lam, 1e-6)
            else:
                raise ConvergenceError(f"no acceptable step at Newton step {it} "
                                       f"(max |dE/dx| = {gnorm:.2e} N)")
            prev_blocks, gprev = st.blocks, gnorm
            x, st = y, sy
            E, g, l = st.E, st.g, st.l
            history.append(E)
        raise ConvergenceError(f"no convergence in {max_iterations} Newton steps "
                               f"(max |dE/dx| = {gnorm:.2e} N > gtol = {gtol:g} N)")

    def _psd_model_factor(self, x, sc: physics.SpringConstants):
        """A factor of the PSD model Hessian (compressed springs' transverse stiffness clamped
        at 0), slightly shifted (a preconditioner only, never a certificate); None if even
        the largest shift fails."""
        Hc = physics.hessian(x, self.network, sc, self.pattern, psd=True)
        s = float(np.abs(Hc.diagonal()).mean()) or 1.0
        for shift in (1e-8, 1e-6, 1e-4):
            F = self._factor(self._shifted(Hc, shift * s), certify=False)
            if F is not None:
                return F
        return None

    def _negative_curvature(self, x, st: physics.State, sc: physics.SpringConstants):
        """A unit direction v over the unknowns with v.H v < ESCAPE_CURVATURE max(diag H),
        and its Rayleigh quotient; None if none is found. Dense eigh on small networks; on
        large ones LOBPCG for the lowest eigenpairs, preconditioned by the PSD model's factor
        (the model exceeds H by the compressed springs' transverse terms, exactly what makes
        H indefinite), which is kept as the next steps' preconditioner."""
        H = st.H
        n = H.shape[0]
        if n == 0:
            return None
        thr = ESCAPE_CURVATURE * float(np.abs(H.diagonal()).max())
        # the next steps' preconditioner: with it, the trust-region CG follows the negative
        # curvature on (LM steps on the PSD model alone took ~3x the Newton steps on hex7)
        self.factor = self._cert_blocks = None
        F = self.factor = self._psd_model_factor(x, sc)
        if n <= ESCAPE_DENSE_MAX:
            import scipy.linalg as sla
            _, V = sla.eigh(H.toarray(), subset_by_index=[0, min(1, n - 1)])
            cands = list(V.T)
        else:
            M = None if F is None else spla.LinearOperator((n, n), matvec=F.solve, dtype=float)
            A = spla.LinearOperator((n, n), matvec=lambda v: physics.sym_matvec(H, v),
                                    dtype=float)
            X = np.random.default_rng(0).standard_normal((n, 3))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # "did not converge": only the sign matters
                _, V = spla.lobpcg(A, X, M=M, largest=False, tol=1e-4,
                                   maxiter=ESCAPE_LOBPCG_ITERATIONS)
            cands = list(np.asarray(V).T)
        best = None
        for v in cands:
            nv = math.sqrt(v @ v)
            if nv == 0 or not np.isfinite(nv):
                continue
            v = v / nv
            q = float(v @ physics.sym_matvec(H, v))
            if q < thr and (best is None or q < best[1]):
                best = (v, q)
        return best

    def _escape(self, x, st: physics.State, sc: physics.SpringConstants, delta: float):
        """A step out of the saddle ``st``: along a direction v of negative curvature, of
        either sign, as long as strain(tau v) <= delta allows, halved until the energy falls
        beyond its round-off and by at least 1e-4 of the quadratic model's prediction (the
        model falls along v: g.v ~ 0, v.H v < 0). Returns the new (x, State), or None."""
        nc = self._negative_curvature(x, st, sc)
        if nc is None:
            return None
        v, q = nc
        if st.g @ v > 0:
            v = -v
        l = st.l
        tau = self._to_boundary(l, np.zeros_like(v), v, delta)
        noise = 1e3 * np.finfo(float).eps * abs(st.E)
        free = self.pattern.free
        for _ in range(60):
            best = None
            for sgn in (1.0, -1.0):
                p = sgn * tau * v
                pred = -(st.g @ p + 0.5 * q * tau * tau)
                y = x.reshape(-1).copy()
                y[free] += p
                y = y.reshape(-1, 2)
                sy = physics.evaluate_state(y, self.network, sc, self.pattern)
                if sy.E < st.E - noise and st.E - sy.E >= 1e-4 * pred and (
                        best is None or sy.E < best[1].E):
                    best = (y, sy)
            if best is not None:
                return best
            tau *= 0.5
            if tau * float(np.abs(v).max()) < 1e-12 * float(l.min()):
                break
        return None

    def _shifted(self, A: sp.csc_matrix, shift: float) -> sp.csc_matrix:
        """A + shift I on the fixed pattern. (``A + shift * eye`` would drop A's explicit
        zeros, e.g. the xy entries of axis-aligned springs on the lattice, and so change the
        sparsity pattern that the symbolic factorisation was analysed for.)"""
        B = copy.copy(A)          # shares A's index arrays (the pattern's): a new data only
        B.data = A.data.copy()
        B.data[self._diag] += shift
        return B

    @staticmethod
    def _cg_rtol(g, gnorm: float, gtol: float) -> float:
        """Relative residual at which the CG returns the (inexact) Newton step: min(1e-2,
        max|g|) (superlinear convergence), but no tighter than needed to bring the linear
        model's gradient to 0.1 gtol (the step that should end the solve)."""
        return max(min(1e-2, gnorm), min(0.1 * gtol / math.sqrt(g @ g), 1e-2))

    def _factor(self, A, certify: bool = True):
        self.factorisations += 1
        return self.linalg.factor_spd(A, certify)

    def _margins(self, st: physics.State, sc: physics.SpringConstants, D=None,
                 uniform: bool = True):
        """Per-spring PSD margin blocks T_e (3 S,): uniform, k_e (b I + (a - b) n n^T) (a
        axial, b transverse fractions of the stiffness, scaled by ``self.margin``), or when
        not ``uniform`` or that is off (large networks, or after it failed), targeted:
        a small floor k_e (MARGIN_FLOOR_TRANSVERSE I + ... n n^T) plus gamma (|D_e| + 0.1
        |D_e|_2 I) for a reference change D (3 S,) of the blocks, so that changes like D
        (either sign) stay covered."""
        S = self.network.n_springs
        nx, ny = st.nx, st.ny

        def radial(fa, fb):       # k (fb I + (fa - fb) n n^T)
            ka, kb = fa * sc.k, fb * sc.k
            kd = ka - kb
            return np.concatenate([kb + kd * nx * nx, kd * nx * ny, kb + kd * ny * ny])

        if uniform and self.margin > 0:
            return radial(self.margin * MARGIN_AXIAL, self.margin * MARGIN_TRANSVERSE)
        g = self.gamma
        if g <= 0:
            return np.zeros(3 * S)
        f = g / MARGIN_GAMMA
        T = radial(f * MARGIN_FLOOR_AXIAL, f * MARGIN_FLOOR_TRANSVERSE)
        if D is not None:
            a, b, c = D[:S], D[S:2 * S], D[2 * S:]
            m = 0.5 * (a + c)
            r = np.sqrt((0.5 * (a - c)) ** 2 + b * b)
            l1, l2 = np.abs(m + r), np.abs(m - r)
            # |D| = (|l1| + |l2|)/2 I + (|l1| - |l2|)/2 (D - m I)/r
            with np.errstate(divide="ignore", invalid="ignore"):
                h = np.where(r > 0, 0.5 * (l1 - l2) / r, 0.0)
            iso = 0.5 * (l1 + l2) + 0.1 * np.maximum(l1, l2)
            T += g * np.concatenate([iso + h * (a - m), h * b, iso + h * (c - m)])
        return T

    def _covers(self, blocks) -> bool:
        """Every spring block K_e(x) - M_e is positive semidefinite (2 x 2: both diagonal
        entries >= 0 and the determinant >= 0); then H(x) = M + sum_e P^T B_e^T (K_e - M_e)
        B_e P is M plus a positive semidefinite matrix, so positive definite because M is."""
        if self._cert_blocks is None or self._gas_on:
            return False
        S = self.network.n_springs
        C = blocks - self._cert_blocks
        cxx, cxy, cyy = C[:S], C[S:2 * S], C[2 * S:]
        return bool(((cxx >= 0) & (cyy >= 0) & (cxx * cyy >= cxy * cxy)).all())

    def _factor_true(self, st: physics.State, sc: physics.SpringConstants, D=None,
                     uniform: bool = True, fallback: bool = True) -> bool:
        """Certify H(x) by pivot-checked factorisations, and keep a verified matrix M <= H(x)
        (M = H(x) - T, T the margins: a sum of per-spring PSD blocks): the Hessian of every
        later state whose spring blocks exceed M's by PSD amounts is then positive definite
        too (``_covers``), which certifies nearby answers (warm solves) without
        refactorising. Margins tried in turn: uniform (while on), targeted at the reference
        change D, none (M = H(x)); a failed kind shrinks for the workspace.

        Small networks (``two_factors``): H(x) is factorised first (the certificate of x
        and the preconditioner: exact, so warm CG steps are short), then M only to verify
        it (its factor is dropped). Large ones: one factorisation, of M, serves as both
        (half the time and memory). False: H(x) is not positive definite (no factor kept),
        or, without ``fallback``, M was not (H(x) itself then not tried)."""
        self.factor = self._cert_blocks = None   # free the old factor first (memory)
        if self._gas_on:        # the margins are per spring block: H(x) itself
            F = self._factor(st.H)
            self.factor = F
            return F is not None
        if self.two_factors:
            F = self._factor(st.H)
            if F is None:
                return False
            self.factor, self._cert_blocks = F, st.blocks
        for kind in ("uniform", "targeted"):
            if kind == "uniform" and (self.margin <= 0 or not uniform) or kind == "targeted" and (
                    D is None or self.gamma <= 0):
                continue
            Mb = st.blocks - self._margins(st, sc, D, uniform=kind == "uniform")
            FM = self._factor(physics.assemble_blocks(self.pattern, Mb))
            if FM is not None:
                if not self.two_factors:
                    self.factor = FM
                self._cert_blocks = Mb
                return True
            if kind == "uniform":
                self.margin = self.margin / 4 if self.margin > 0.01 else 0.0
            else:
                self.gamma /= 2
        if self.two_factors:
            return True
        if not fallback:
            return False
        F = self._factor(st.H)
        if F is None:
            return False
        self.factor, self._cert_blocks = F, st.blocks
        return True

    def _certify(self, st: physics.State, sc: physics.SpringConstants, prev_blocks=None) -> bool:
        """True if the reduced Hessian at ``st`` is certified positive definite: by the kept
        factor's verified matrix M when every spring block exceeds M's by a PSD amount,
        else by a new pivot-checked factorisation (``_factor_true``), the targeted margins
        from the drift since the last certified answer, or for a first answer from the
        last step's change."""
        if self._covers(st.blocks):
            self.certified_by_kept_factor += 1
            ok = True
        else:
            ref = self._answer_blocks if self._answer_blocks is not None else prev_blocks
            ok = self._factor_true(st, sc, None if ref is None else st.blocks - ref)
        if ok:
            self._answer_blocks = st.blocks
        return ok

    def _steihaug(self, H, g, l, delta: float, rtol: float, maxiter: int = 30):
        """Steihaug-Toint truncated preconditioned CG for min g.p + p.H.p/2 within
        strain(p) <= delta. Returns (p, status), status "interior" (the Newton step, to
        rtol), "boundary" (negative curvature or the radius met), "no convergence"
        (truncated after maxiter: still a descent step)."""
        precond = self.factor.solve
        if self.backend == "amg":       # a V-cycle, not an exact solve of a nearby matrix
            maxiter = max(maxiter, AMG_CG_MAXITER)
        lmin = float(l[self._capped].min())
        p = np.zeros_like(g)
        r = -g
        z = precond(r)
        d = z
        rz = r @ z
        gn = math.sqrt(g @ g)
        for _ in range(maxiter):
            self.cg_iterations += 1
            Hd = physics.sym_matvec(H, d)
            dHd = d @ Hd
            if dHd <= 0:
                return p + self._to_boundary(l, p, d, delta) * d, "boundary"
            alpha = rz / dHd
            p_new = p + alpha * d
            if not self._within(l, p_new, delta, lmin):
                return p + self._to_boundary(l, p, d, delta) * d, "boundary"
            p = p_new
            r = r - alpha * Hd
            if math.sqrt(r @ r) <= rtol * gn:
                return p, "interior"
            z = precond(r)
            rz_new = r @ z
            d = z + (rz_new / rz) * d
            rz = rz_new
        return p, "no convergence"

    def _spring_change(self, v):
        """Change of every capped spring vector (K, 2) for a step v over the unknowns."""
        dp = np.zeros(2 * self.network.n_nodes)
        dp[self.pattern.free] = v
        e = self._cap_ends
        return np.stack([dp[e[0]] - dp[e[2]], dp[e[1]] - dp[e[3]]], axis=1)

    def _to_boundary(self, l, p, d, delta: float) -> float:
        """Largest tau >= 0 with strain(p + tau d) <= delta: per spring, |a + tau b| <= delta l
        is a quadratic inequality in tau; the smallest of its roots."""
        a, b = self._spring_change(p), self._spring_change(d)
        lc = l[self._capped]
        bb = np.einsum("ij,ij->i", b, b)
        ab = np.einsum("ij,ij->i", a, b)
        aa = np.einsum("ij,ij->i", a, a)
        ok = bb > 0
        disc = np.maximum(ab[ok] ** 2 - bb[ok] * (aa[ok] - (delta * lc[ok]) ** 2), 0.0)
        tau = (-ab[ok] + np.sqrt(disc)) / bb[ok]
        return float(max(tau.min(), 0.0)) if len(tau) else 0.0


def _trf_minimise(network: Network, x0, sc, gtol: float, max_iterations: int, params: Params):
    """The paper's solver: least_squares TRF with an explicit sparse Jacobian."""
    a, s = network.anchor, network.anchor_edge_node
    keep = np.ones(2 * network.n_nodes, dtype=bool)
    keep[[2 * a, 2 * a + 1]] = False
    cols = np.flatnonzero(keep)
    base = x0.reshape(-1).copy()
    w = math.sqrt(params.module.k_membrane) * params.module.membrane_rest_length

    def embed(z):
        y = base.copy()
        y[cols] = z
        return y.reshape(-1, 2)

    def fun(z):
        x = embed(z)
        d = x[s] - x[a]
        return np.append(physics.residuals(x, network, sc), w * math.atan2(d[1], d[0]))

    def jac(z):
        x = embed(z)
        J = physics.residual_jacobian(x, network, sc)[:, cols]
        d = x[s] - x[a]
        l2 = d @ d
        row = sp.csr_matrix(([-w * d[1] / l2, w * d[0] / l2],
                             ([0, 0], [np.searchsorted(cols, 2 * s),
                                       np.searchsorted(cols, 2 * s + 1)])),
                            shape=(1, len(cols)))
        return sp.vstack([J, row], format="csr")

    # TRF with the sparse Jacobian (tr_solver lsmr, as scipy picks for sparse J). Its steps are
    # accepted by comparing costs in float64, so it cannot certify max|dE/dx| below about
    # sqrt(eps E lambda): tight lsmr tolerances and Jacobian scaling get it to ~1e-6 N on the
    # 209 sheet; ftol and xtol at 1e-15 only stop it once it is at that floor.
    res = least_squares(fun, base[cols], jac=jac, method="trf", gtol=gtol, ftol=1e-15,
                        xtol=1e-15, x_scale="jac", max_nfev=max_iterations * 10,
                        tr_options={"atol": 1e-12, "btol": 1e-12})
    return embed(res.x), int(res.nfev), res.message


def public_gauge_solve(minimise, network: Network, x, far: int, gtol: float, public_g):
    """Minimise in the internal gauge (anchor pinned, ``far`` node's y held; ``FastSolver``)
    and return the answer in the public one (anchor edge at 0 deg). The held dof carries a
    reaction ~ the sum of the residual torques, so the tolerance starts at gtol / 2 and
    tightens 100x until the public gauge's gradient meets gtol too (or it is below 1e-14).
    ``minimise(xi, tol)`` -> (xi, E, iterations, extra, history); ``public_g(x, rot, extra)``
    -> the gradient over the public gauge's free dofs at the rotated answer x.
    Returns (x, E, iterations, g, history)."""
    a, s = network.anchor, network.anchor_edge_node
    tol, iters, xi = 0.5 * gtol, 0, _rotate_to_axis(x, a, far)
    while True:
        xi, E, it, extra, hist = minimise(xi, tol)
        iters += it
        x, rot = _rotate_to_axis(xi, a, s, with_rotation=True)
        g = public_g(x, rot, extra)
        if np.abs(g).max() <= gtol or tol < 1e-14:
            return x, E, iters, g, hist
        tol *= 0.01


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
    if network.n_modules < LARGE_SHEET_MODULES or params.gas.fraction > 0:
        return False
    try:
        from mpi4py import MPI  # noqa: F401  (before petsc4py: it then shares MPI's state)
    except ImportError:
        return False
    from .petsc_linalg import available
    return available()


def solve_equilibrium(network: Network, levels, params: Params, x0=None, *,
                      solver: str = "fast", workspace: FastSolver | None = None,
                      boundary_active: bool | None = None) -> EquilibriumResult:
    """Equilibrium positions of ``network`` at module levels ``levels`` (M,) in [0, 1].

    x0 : (N, 2) start [mm]; default the lattice at the mean free radius. It is rotated
        about the anchor so that the anchor edge lies at 0 deg.
    workspace : a ``FastSolver`` for this network, reused across calls (warm solves); its
        adaptive state (``FastSolver``) changes the Newton path. Where the start leads to one
        minimum the answer agrees with a fresh workspace's to the tolerance; a network with
        several stable states can end in another one (random7_4 at k_i 7.2 / 16.75 N/mm
        alternated between two, 2026-12-17): pass a fresh workspace for a state that is a
        function of (x0, levels, params) alone.
    boundary_active : starting state of the strain-limiting boundary springs (default off);
        the active set is then iterated to consistency.
    A "fast" solve of a network of LARGE_SHEET_MODULES modules or more, without a workspace
    or a boundary_active start, runs ``distributed.solve_equilibrium_distributed`` on this
    process alone if petsc4py with MUMPS is installed and the gas term is off (the module
    docstring; result solver "petsc").
    Raises ConvergenceError when no verified minimum is found; warns when not in regime.
    """
    if solver not in SOLVERS:
        raise InputError(f"solver {solver!r}: expected one of {', '.join(SOLVERS)}")
    if solver == "trf" and params.gas.fraction > 0:
        raise InputError(f"solver 'trf' with [gas] fraction = {params.gas.fraction:g}: the "
                         "paper's least-squares solver has no gas term; expected solver 'fast' "
                         "or fraction 0")
    levels = check_levels(levels, network.n_modules)
    if x0 is None:
        x0 = lattice_guess(network, levels, params)
    x0 = np.asarray(x0, dtype=float)
    if x0.shape != (network.n_nodes, 2) or not np.isfinite(x0).all():
        raise InputError(f"x0 has shape {x0.shape} or non-finite values; expected finite "
                         f"({network.n_nodes}, 2)")
    if solver == "fast" and workspace is None and boundary_active is None \
            and large_sheet_path(network, params):
        from .distributed import self_comm, solve_equilibrium_distributed
        return solve_equilibrium_distributed(network, levels, params, x0, comm=self_comm())
    gtol, itmax = params.solver.gtol, params.solver.max_iterations
    P = params.boundary.max_perimeter
    active = bool(boundary_active) and P > 0
    if solver == "fast" and workspace is None:
        workspace = FastSolver(network)
    if workspace is not None and workspace.network is not network:
        raise InputError("workspace was built for another network")
    t0 = time.perf_counter()
    x = apply_gauge(x0, network)
    esc0 = workspace.saddle_escapes if solver == "fast" else 0
    msg = ""

    def solve_at(sc, x):
        nonlocal msg
        if solver == "fast":
            free_pub = physics.free_dofs(network)
            return public_gauge_solve(
                lambda xi, tol: workspace.minimise(xi, sc, tol, itmax), network, x,
                workspace.far, gtol,
                lambda x, rot, gfull: (gfull.reshape(-1, 2) @ rot.T).reshape(-1)[free_pub])
        xt, iters, msg = _trf_minimise(network, x, sc, gtol, itmax, params)
        x = apply_gauge(xt, network)
        return x, physics.energy(x, network, sc), iters, None, ()

    x, E, iters, g, hist, active, per, sc = active_set_solve(network, levels, params, x,
                                                             active, solve_at)
    seconds = time.perf_counter() - t0
    # The shared post-check: gradient on the energy (for fast, the loop's last one, at the
    # same x), and a minimum (a Cholesky factorisation succeeds: fast did it at x already).
    if solver == "trf":
        g = physics.gradient(x, network, sc).reshape(-1)[physics.free_dofs(network)]
    gnorm = float(np.abs(g).max()) if len(g) else 0.0
    if gnorm > gtol:
        raise ConvergenceError(f"{solver} stopped with max |dE/dx| = {gnorm:.2e} N > gtol = "
                               f"{gtol:g} N" + (f" ({msg})" if solver == "trf" else ""))
    if solver == "trf":
        la = LinearAlgebra()
        H = physics.hessian(x, network, sc, physics.hessian_pattern(network))
        if la.factor_spd(H) is None:
            raise ConvergenceError("trf stopped at a stationary point that is not a minimum: "
                                   "the reduced Hessian is not positive definite (saddle)")
    ok, msgs = check_regime(x, network, params)
    if not ok:
        warnings.warn("equilibrium outside the model's regime: " + "; ".join(msgs),
                      RuntimeWarning, stacklevel=2)
    x.setflags(write=False)
    return EquilibriumResult(x=x, energy=E, converged=True, in_regime=ok, regime_messages=msgs,
                             iterations=iters, seconds=seconds, gradient_norm=gnorm,
                             solver=solver, boundary_active=active, perimeter=per,
                             energy_history=hist,
                             saddle_escapes=(workspace.saddle_escapes - esc0
                                             if solver == "fast" else 0))
