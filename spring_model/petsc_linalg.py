"""PETSc linear algebra for large sheets: the fast solver's ``amg`` backend.

petsc4py (with MUMPS, as Debian's python3-petsc4py brings) is optional and imported on first
use, so that ``spring_model`` imports with numpy and scipy alone.

- ``inertia(H)``: the numbers of negative, zero and positive pivots of a sparse LDL^T of the
  symmetric matrix H (MUMPS, symmetric indefinite: 1 x 1 and 2 x 2 pivots), each column of
  the factor discarded once it has been used (ICNTL(31) = 1): by Sylvester's law of inertia
  they are the signs of H's eigenvalues, so H is positive definite iff every pivot is > 0.
  A pivot below NULL_PIVOT x ||H|| counts as zero (null pivot detection, ICNTL(24) = 1 and
  CNTL(3)), as ``solvers.pivots_positive`` treats a pivot below 1e-10 of the largest.
  Memory: the multifrontal work space only, not the factor (at 1e5 modules MUMPS estimates
  241 MB against 1,051 MB with the factor kept).
- ``AmgPreconditioner(H, near_null)``: smoothed-aggregation algebraic multigrid (PETSc GAMG)
  with the rigid motions as near null space; ``apply`` is one V-cycle, a symmetric positive
  definite operator for conjugate gradients. Memory O(nnz(H)).
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .errors import InputError

NULL_PIVOT = 1e-10


def require_petsc():
    """PETSc (petsc4py) with MUMPS, or InputError saying what to install."""
    try:
        from petsc4py import PETSc
    except ImportError as e:
        raise InputError("backend 'amg' needs petsc4py (Debian: apt-get install "
                         f"python3-petsc4py): {e}") from None
    if not PETSc.Sys.hasExternalPackage("mumps"):
        raise InputError("backend 'amg' needs PETSc built with MUMPS; this petsc4py has none")
    return PETSc


def available() -> bool:
    """True if petsc4py with MUMPS can be imported."""
    try:
        require_petsc()
    except InputError:
        return False
    return True


def _mat(H: sp.spmatrix):
    """A PETSc AIJ copy of the symmetric matrix H: a CSC H's arrays are the CSR arrays of
    H^T = H, handed over without a scipy copy when they are sorted and of PETSc's int."""
    PETSc = require_petsc()
    if H.format not in ("csr", "csc"):
        H = H.tocsr()
    if not H.has_sorted_indices:
        H = H.sorted_indices()
    it = PETSc.IntType
    A = PETSc.Mat().createAIJ(size=H.shape, csr=(np.asarray(H.indptr, dtype=it),
                                                 np.asarray(H.indices, dtype=it),
                                                 np.asarray(H.data, dtype=float)),
                              comm=PETSc.COMM_SELF)
    A.assemble()
    A.setOption(PETSc.Mat.Option.SYMMETRIC, True)
    return A


def inertia(H: sp.spmatrix) -> tuple[int, int, int]:
    """(negative, zero, positive) pivot counts of a sparse LDL^T of the symmetric H."""
    if H.shape[0] == 0:
        return 0, 0, 0
    A = _mat(H)
    try:
        return mat_inertia(A)
    finally:
        A.destroy()


def mat_inertia(A, prefix: str | None = None) -> tuple[int, int, int]:
    """``inertia`` of a symmetric PETSc matrix A, sequential or distributed over A's
    communicator (then with ICNTL(13) = 1, which PETSc needs for the global inertia).
    ``prefix``: the options prefix under which PETSc options reach the factorisation."""
    PETSc = require_petsc()
    n = A.getSize()[0]
    ksp = PETSc.KSP().create(comm=A.getComm())
    try:
        ksp.setOperators(A)
        if prefix:
            ksp.setOptionsPrefix(prefix)
        ksp.setType("preonly")
        pc = ksp.getPC()
        pc.setType("cholesky")
        pc.setFactorSolverType("mumps")
        pc.setFactorSetUpSolverType()
        F = pc.getFactorMatrix()
        F.setMumpsIcntl(4, 0)            # no MUMPS messages
        if A.getComm().getSize() > 1:
            F.setMumpsIcntl(13, 1)       # no ScaLAPACK root: PETSc's parallel inertia
        F.setMumpsIcntl(31, 1)           # discard the factors: only the inertia is wanted
        F.setMumpsIcntl(24, 1)           # null pivot detection ...
        F.setMumpsCntl(3, NULL_PIVOT)    # ... below NULL_PIVOT x ||H||
        if prefix:
            ksp.setFromOptions()
        try:
            pc.setUp()
        except PETSc.Error as e:         # e.g. MUMPS out of work space: never a silent "yes"
            raise ArithmeticError(f"MUMPS factorisation of the {n} x {n} Hessian failed "
                                  f"(INFOG(1) = {F.getMumpsInfog(1)}): {e}") from None
        neg, zero, pos = (int(v) for v in F.getInertia())
    finally:
        ksp.destroy()
    if neg + zero + pos != n:            # pragma: no cover - a PETSc contract
        raise ArithmeticError(f"MUMPS inertia {neg, zero, pos} does not add up to n = {n}")
    return neg, zero, pos


def positive_definite(H: sp.spmatrix) -> bool:
    """Every pivot of H's LDL^T positive and none null (``inertia``)."""
    neg, zero, _ = inertia(H)
    return neg == 0 and zero == 0


class AmgPreconditioner:
    """One V-cycle of smoothed-aggregation AMG (PETSc GAMG, Chebyshev-Jacobi smoothing) on
    the symmetric positive definite H (F, F); ``near_null`` (F, k): the rigid motions
    restricted to the unknowns (orthonormalised here)."""

    def __init__(self, H: sp.spmatrix, near_null: np.ndarray):
        PETSc = require_petsc()
        self._A = _mat(H)
        Q, _ = np.linalg.qr(np.asarray(near_null, dtype=float))
        vecs = []
        for j in range(Q.shape[1]):
            v = self._A.createVecLeft()
            v.setArray(np.ascontiguousarray(Q[:, j]))
            vecs.append(v)
        self._A.setNearNullSpace(PETSc.NullSpace().create(vectors=vecs,
                                                          comm=PETSc.COMM_SELF))
        self._pc = PETSc.PC().create(comm=PETSc.COMM_SELF)
        self._pc.setOperators(self._A)
        self._pc.setType("gamg")
        self._pc.setUp()
        self._x = self._A.createVecLeft()
        self._y = self._A.createVecLeft()

    def apply(self, r: np.ndarray) -> np.ndarray:
        self._x.setArray(r)
        self._pc.apply(self._x, self._y)
        return self._y.getArray().copy()

    def __del__(self):
        for o in ("_pc", "_A", "_x", "_y"):
            if hasattr(self, o):
                getattr(self, o).destroy()
