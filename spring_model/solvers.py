"""The SciPy backend of the Newton method (``newton``): ``FastSolver``, one workspace per
network, on SciPy sparse matrices with a sparse Cholesky (CHOLMOD when scikit-sparse is
installed, else SuperLU with the pivots' signs checked) or, opt-in, ``backend="amg"``
(petsc4py with MUMPS: an algebraic-multigrid V-cycle preconditions, a MUMPS inertia
certifies; memory O(nnz)).

The kept factor (of H at a certified state, of a verified M = H - T, or of the shifted PSD
model) preconditions every step's CG and, with its verified matrix, certifies later answers
(``newton.Certificate``); it is refreshed when a CG gets long. It changes how many CG
iterations a step takes, never the step. Every matrix handed to the factorisation has the
workspace's fixed sparsity pattern (CHOLMOD's numeric factorisation assumes the analysed
pattern; see ``LinearAlgebra.factor_spd``).
"""
from __future__ import annotations

import copy
import itertools

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from . import newton, physics
from .errors import InputError
from .gauge import far_node, internal_fixed_dofs, rigid_motions, to_internal
from .network import LINK, Network, lattice_positions

try:  # CHOLMOD: several times faster than SuperLU on large sheets; optional.
    from sksparse.cholmod import CholmodNotPositiveDefiniteError, analyze as _cholmod_analyze
    HAVE_CHOLMOD = True
except ImportError:  # pragma: no cover - exercised where scikit-sparse is absent
    HAVE_CHOLMOD = False

# Networks up to this many unknowns keep two factors at a certificate (``newton.
# Certificate.two_factors``: H as the exact preconditioner, M to verify) and start with the
# uniform certificate margins; larger ones keep one (memory) and use the targeted ones.
MARGIN_UNIFORM_MAX_DOFS = 20000
# A CG this long refreshes the kept factor at the next solve: about what a factorisation
# costs in CG iterations (small networks) or half of it (large ones, from REFACTOR_CG_DOFS).
REFACTOR_CG = 12
REFACTOR_CG_LARGE = 20
REFACTOR_CG_DOFS = 1_500_000
NESDIS_MIN_DOFS = 200000
ESCAPE_DENSE_MAX = 1500   # negative curvature by dense eigh up to this many unknowns


def pivots_positive(d) -> bool:
    """Every pivot > 1e-10 of the largest (condition < 1e10). A zero mode (a mechanism such
    as a single-node hinge) leaves a pivot at the solve's round-off, ~1e-12 of the largest;
    the softest physical mode of the 209 sheet is ~1e-4 of it."""
    return bool(len(d) == 0 or d.min() > 1e-10 * np.abs(d).max())


class _Factor:
    """What a factorisation gives the solver: ``solve``, the preconditioner of its CG: the
    factor's solve for a Cholesky factor, one V-cycle for ``amg``. ``None`` from
    ``factor_spd`` means not positive definite."""

    def __init__(self, solve):
        self.solve = solve


BACKENDS = ("cholmod", "superlu", "amg")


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
            if not pivots_positive(f.D()):
                return None
            return _Factor(f.solve_A)
        # SuperLU without row pivoting on a symmetric ordering: P H P^T = L U with
        # U = D L^T, so H is positive definite iff every pivot (diag of U) is > 0.
        try:
            lu = spla.splu(H, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                           options={"SymmetricMode": True})
        except RuntimeError:  # exactly singular
            return None
        if not np.array_equal(lu.perm_r, lu.perm_c) or not pivots_positive(lu.U.diagonal()):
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
        return _Factor(vcycle)




class _State:
    """The SciPy backend's state at one point: positions X (N, 2) and ``physics.State``'s
    fields, with H, the PSD model C and the diagonal scale made on first use."""
    __slots__ = ("X", "ps", "E", "g", "gfull", "l", "blocks", "nx", "ny", "ident", "_C",
                 "_scale", "_dmax")

    def __init__(self, X, ps: physics.State, ident: int):
        self.X, self.ps, self.ident = X, ps, ident
        self.E, self.g, self.gfull, self.l = ps.E, ps.g, ps.gfull, ps.l
        self.blocks, self.nx, self.ny = ps.blocks, ps.nx, ps.ny
        self._C = self._scale = self._dmax = None

    @property
    def H(self) -> sp.csc_matrix:
        return self.ps.H


class FastSolver:
    """Newton workspace for one network on SciPy (module docstring): the Hessian pattern
    and the symbolic factorisation are built once and reused for every solve (warm
    starts, time steps). The internal gauge is ``gauge``'s (anchor pinned, far node's y
    held); ``equilibrium.solve_equilibrium`` rotates answers into the public one.

    Adaptive state, carried over from one solve to the next (``adaptive_state()``): the
    kept factor (the next CG's preconditioner), the certificate's verified matrix and
    margin scales (``newton.Certificate``), and counters (``factorisations``,
    ``certified_by_kept_factor``, ``cg_iterations``, ``saddle_escapes``). None of it changes
    the Newton path (the steps are solved to ``newton.cg_rtol``) nor which minimum is
    accepted, only the work; ``reset()`` returns the workspace to its fresh state.
    """

    def __init__(self, network: Network, backend: str | None = None, max_strain: float = 0.5,
                 max_escapes: int = newton.MAX_ESCAPES):
        self.network = network
        self.max_strain = max_strain
        self.max_escapes = max_escapes
        self.far = far_node(network)
        fixed = np.zeros(2 * network.n_nodes, dtype=bool)
        fixed[internal_fixed_dofs(network, self.far)] = True
        self._free = np.flatnonzero(~fixed)
        self.backend = backend
        # a Cholesky factor's pivots are checked; the amg backend's MUMPS inertia is not
        self.pivot_checked = backend != "amg"
        self._near_null = (rigid_motions(lattice_positions(network, 1.0), network.anchor)
                           [self._free] if backend == "amg" else None)
        self._set_pattern(modules=False)
        self.two_factors = self.pattern.size <= MARGIN_UNIFORM_MAX_DOFS
        self._modules_on = False
        self._sc = None
        self._ids = itertools.count()
        self.reset()
        self._capped = network.kind != LINK
        # a view, not a copy, when every spring is capped (0.4 kB per module)
        self._cap_ends = (self.pattern.ends if self._capped.all()
                          else self.pattern.ends[:, self._capped])

    def _set_pattern(self, modules: bool) -> None:
        self.pattern = physics.hessian_pattern(self.network, self._free, modules=modules)
        pat = self.pattern     # data slot of every diagonal entry (each column has one)
        cols = np.repeat(np.arange(pat.size), np.diff(pat.indptr))
        self._diag = np.flatnonzero(pat.indices == cols)
        assert len(self._diag) == pat.size

    def _use_modules(self, on: bool) -> None:
        """A solve with a per-module term (the pneumatic model, the gas) needs every pair
        of a module's nodes in the pattern: the first one rebuilds the pattern (and so
        forgets the adaptive state and the symbolic analysis); the pattern stays (a superset
        serves spring-only solves too). With the term every answer is certified by a
        pivot-checked factorisation of its own Hessian."""
        if on and self.pattern.module_scatter is None:
            self._set_pattern(modules=True)
            self.reset()
        self._modules_on = on

    def reset(self) -> None:
        """Forget every adaptive state (class docstring)."""
        self.linalg = LinearAlgebra(self.backend, self._near_null)
        self.factor = None          # the kept factor: the preconditioner of the next CG
        self._factor_of = None      # (state id, kind, mu) when it factorises that matrix
        self._stale = False         # the last CG was long: refresh before the next
        self.certificate = newton.Certificate(1.0 if self.two_factors else 0.0,
                                              self.two_factors)
        self.factorisations = 0
        self.cg_iterations = 0
        self.saddle_escapes = 0

    @property
    def certified_by_kept_factor(self) -> int:
        return self.certificate.by_kept

    @property
    def margin(self) -> float:
        return self.certificate.margin

    @property
    def gamma(self) -> float:
        return self.certificate.gamma

    def adaptive_state(self) -> dict:
        """The state that carries over to the next solve (class docstring), as numbers."""
        c = self.certificate
        return {"has_factor": self.factor is not None,
                "factor_certifies": c.cert_blocks is not None,
                "has_answer_blocks": c.answer_blocks is not None,
                "margin": c.margin, "gamma": c.gamma,
                "factorisations": self.factorisations,
                "certified_by_kept_factor": c.by_kept}

    def to_internal(self, x):
        """x rotated about the anchor so that the chord anchor -> far node lies along +x."""
        return to_internal(x, self.network, self.far)

    def minimise(self, x0, sc: physics.SpringConstants, gtol: float, max_iterations: int):
        """``newton.minimise`` from x0 (N, 2, internal gauge) at the spring constants sc.
        Returns (x (N, 2), E, iterations, full gradient (2 N,), energy history)."""
        self._use_modules(sc.has_module_term)
        self._sc = sc
        m = newton.minimise(self, np.asarray(x0, dtype=float), gtol, max_iterations,
                            self.certificate, self.max_escapes, per_spring=not self._modules_on)
        self.saddle_escapes += m.escapes
        st = m.state
        return st.X, st.E, m.iterations, st.gfull, m.history

    def state_at(self, x, sc: physics.SpringConstants) -> _State:
        """The backend's state at x (N, 2, internal gauge) for spring constants sc."""
        self._use_modules(sc.has_module_term)
        self._sc = sc
        return self.evaluate(x)

    # -- the backend operations (``newton.Backend``) -------------------------------------
    def evaluate(self, X) -> _State:
        X = np.asarray(X, dtype=float).reshape(-1, 2)
        return _State(X, physics.evaluate_state(X, self.network, self._sc, self.pattern),
                      next(self._ids))

    def moved(self, st: _State, p):
        y = st.X.reshape(-1).copy()
        y[self.pattern.free] += p
        return y.reshape(-1, 2)

    @staticmethod
    def dot(a, b) -> float:
        return float(a @ b)

    @staticmethod
    def max_abs(v) -> float:
        return float(np.abs(v).max()) if len(v) else 0.0

    @staticmethod
    def all_min(v: float) -> float:
        return v

    @staticmethod
    def all_max(v: float) -> float:
        return v

    @staticmethod
    def all_true(v: bool) -> bool:
        return bool(v)

    def hess_matvec(self, st: _State, v):
        return physics.sym_matvec(st.H, v)

    def _model(self, st: _State) -> sp.csc_matrix:
        if st._C is None:
            st._C = physics.hessian(st.X, self.network, self._sc, self.pattern, psd=True)
        return st._C

    def model_matvec(self, st: _State, v):
        return physics.sym_matvec(self._model(st), v)

    def diag_scale(self, st: _State) -> float:
        if st._scale is None:
            d = np.abs(st.H.data[self._diag])
            st._scale, st._dmax = float(d.mean()) if len(d) else 0.0, float(d.max(initial=0))
        return st._scale

    def max_diag(self, st: _State) -> float:
        self.diag_scale(st)
        return st._dmax

    def preconditioner(self, st: _State, kind: str, mu: float, fresh: bool):
        """The kept factor's solve; a new factor when there is none, when the last CG was
        long, or on request (``fresh``): for a Newton step of H(st) itself if it is
        positive definite, else (and for a PSD-model step) of C(st) + (mu + 1e-12) s I.
        None: a fresh factor was asked for and the kept one already factorises this
        matrix."""
        key = (st.ident, kind, mu)
        if fresh and self._factor_of in (key, (st.ident, "C", mu)):
            return None
        if self.factor is None or self._stale or fresh:
            self.factor = self._factor_of = None  # one factor alive at a time (memory)
            self._stale = False
            s = self.diag_scale(st) or 1.0
            if kind == "H" and self.backend != "amg":
                self.factor = self._factor(st.H)
                if self.factor is not None:
                    self._factor_of = key
                    if not self._modules_on:          # a pivot-checked factor of H: verified
                        self.certificate.cert_blocks = st.blocks
            if self.factor is None:
                m = mu if kind == "C" else 0.0
                self.factor = self._factor(self._shifted(self._model(st), (m + 1e-12) * s),
                                           certify=False)
                self._factor_of = (st.ident, "C", m)
            if self.factor is None:
                return None
        return self.factor.solve

    def note_cg(self, iterations: int) -> None:
        self.cg_iterations += iterations
        limit = REFACTOR_CG if self.pattern.size <= REFACTOR_CG_DOFS else REFACTOR_CG_LARGE
        if iterations >= limit:
            self._stale = True

    def spring_change(self, p):
        dp = np.zeros(2 * self.network.n_nodes)
        dp[self.pattern.free] = p
        e = self._cap_ends
        return np.stack([dp[e[0]] - dp[e[2]], dp[e[1]] - dp[e[3]]])

    def capped_lengths(self, st: _State):
        return st.l[self._capped]

    def spring_k(self):
        return self._sc.k

    def positive_definite(self, blocks, keep: bool) -> bool:
        if keep:
            self.factor = None                    # one factor alive at a time (memory)
        F = self._factor(physics.assemble_blocks(self.pattern, blocks))
        if F is not None and keep:
            self.factor, self._factor_of, self._stale = F, None, False
        return F is not None

    def hessian_positive_definite(self, st: _State, keep: bool) -> bool:
        if keep:
            self.factor = None
        F = self._factor(st.H)
        if F is not None and keep:
            self.factor, self._factor_of, self._stale = F, None, False
        return F is not None

    def negative_curvature(self, st: _State):
        """A unit direction v with v.H v < ESCAPE_CURVATURE max|diag H| and its Rayleigh
        quotient, or None: dense eigh up to ESCAPE_DENSE_MAX unknowns, else
        ``newton.lobpcg`` preconditioned by the PSD model's factor (the model exceeds H by
        the compressed springs' transverse terms, exactly what makes H indefinite), which
        is kept as the next steps' preconditioner."""
        H = st.H
        n = H.shape[0]
        if n == 0:
            return None
        self.factor = None
        s = self.diag_scale(st) or 1.0
        for shift in (1e-8, 1e-6, 1e-4):
            self.factor = self._factor(self._shifted(self._model(st), shift * s),
                                       certify=False)
            if self.factor is not None:
                break
        self._factor_of = None
        if n > ESCAPE_DENSE_MAX:
            M = self.factor.solve if self.factor is not None else (lambda r: r)
            return newton.lobpcg(self, st, M, seed=0)
        import scipy.linalg as sla
        thr = newton.ESCAPE_CURVATURE * self.max_diag(st)
        _, V = sla.eigh(H.toarray(), subset_by_index=[0, min(1, n - 1)])
        best = None
        for v in V.T:
            v = v / np.sqrt(v @ v)
            q = float(v @ physics.sym_matvec(H, v))
            if q < thr and (best is None or q < best[1]):
                best = (v, q)
        return best

    # -- factorisations ----------------------------------------------------------------
    def _shifted(self, A: sp.csc_matrix, shift: float) -> sp.csc_matrix:
        """A + shift I on the fixed pattern. (``A + shift * eye`` would drop A's explicit
        zeros, e.g. the xy entries of axis-aligned springs on the lattice, and so change the
        sparsity pattern that the symbolic factorisation was analysed for.)"""
        B = copy.copy(A)          # shares A's index arrays (the pattern's): a new data only
        B.data = A.data.copy()
        B.data[self._diag] += shift
        return B

    def _factor(self, A, certify: bool = True):
        self.factorisations += 1
        return self.linalg.factor_spd(A, certify)
