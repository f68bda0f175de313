"""Spring energy, its gradient and Hessian, and the TRF residuals: pure functions of
(positions, network, spring constants). E = sum_e 1/2 k_e (l_e - l0_e)^2 [N mm]."""
from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

try:  # the mat-vec kernels without scipy's per-call dispatch (~10 us at 209 modules)
    from scipy.sparse._sparsetools import csc_matvec as _csc_matvec
    from scipy.sparse._sparsetools import csr_matvec as _csr_matvec
except ImportError:  # pragma: no cover - other scipy layouts
    _csr_matvec = _csc_matvec = None

from .network import LINK, MEMBRANE, SLEEVE, Network
from .params import Params, k_internal_of_level, radius_of_level


@dataclass(frozen=True)
class SpringConstants:
    """k : (S,) stiffness [N/mm]; l0 : (S,) rest length [mm]."""
    k: np.ndarray
    l0: np.ndarray


def spring_constants(network: Network, levels, params: Params,
                     boundary_active: bool = False) -> SpringConstants:
    """Stiffness and rest length of every spring at module levels ``levels`` (M,)."""
    mp = params.module
    s = np.asarray(levels, dtype=float)
    kind = network.kind
    k = np.zeros(network.n_springs)
    l0 = network.rest_fixed.copy()
    k[network.internal] = k_internal_of_level(s, mp)[:, None]
    l0[network.internal] = radius_of_level(s, mp)[:, None]
    k[kind == MEMBRANE] = mp.k_membrane
    l0[kind == MEMBRANE] = mp.membrane_rest_length
    k[kind == LINK] = params.attachment.k_link
    k[kind == SLEEVE] = params.sleeve.stiffness
    nb = len(network.boundary)
    l0[network.boundary] = params.boundary.max_perimeter / max(nb, 1)
    if boundary_active:
        k[network.boundary] = params.boundary.stiffness
    assert not np.isnan(l0[k > 0]).any()
    l0[np.isnan(l0)] = 0.0
    return SpringConstants(k=k, l0=l0)


def spring_geometry(x: np.ndarray, network: Network):
    """d : (S, 2) vector a -> b [mm]; l : (S,) length [mm]."""
    d = x[network.springs[:, 1]] - x[network.springs[:, 0]]
    return d, np.sqrt(np.einsum("ij,ij->i", d, d))


def energy(x: np.ndarray, network: Network, sc: SpringConstants) -> float:
    _, l = spring_geometry(x, network)
    return float(0.5 * np.dot(sc.k, (l - sc.l0) ** 2))


def _tension_over_length(k, l0, l):
    """c = k (1 - l0/l) = f / l [N/mm]; exact k for zero-length springs."""
    with np.errstate(divide="ignore", invalid="ignore"):
        c = k * (1.0 - np.where(l0 > 0, l0 / l, 0.0))
    return c


def gradient(x: np.ndarray, network: Network, sc: SpringConstants) -> np.ndarray:
    """dE/dx, (N, 2) [N]: spring e pulls a towards b with f = k (l - l0)."""
    d, l = spring_geometry(x, network)
    fd = _tension_over_length(sc.k, sc.l0, l)[:, None] * d
    n = network.n_nodes
    a, b = network.springs[:, 0], network.springs[:, 1]
    g = np.empty((n, 2))
    for c in range(2):
        g[:, c] = np.bincount(b, fd[:, c], minlength=n) - np.bincount(a, fd[:, c], minlength=n)
    return g


def spring_hessian_blocks(x, network: Network, sc: SpringConstants, psd: bool = False):
    """(S, 2, 2) block K_e with H_bb = H_aa = K_e, H_ab = -K_e.

    K_e = k n n^T + c (I - n n^T), c = k (1 - l0/l). A compressed spring (c < 0) makes K_e
    indefinite; ``psd=True`` clamps c at 0 (a Gauss-Newton-like model, always PSD)."""
    d, l = spring_geometry(x, network)
    c = _tension_over_length(sc.k, sc.l0, l)
    if psd:
        c = np.maximum(c, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.where(l > 0, (sc.k - c) / (l * l), 0.0)
    K = w[:, None, None] * d[:, :, None] * d[:, None, :]
    K[:, 0, 0] += c
    K[:, 1, 1] += c
    return K


@dataclass(frozen=True)
class HessianPattern:
    """Sparsity of the reduced Hessian and the scatter maps, built once per network.

    free : (F,) full dof index (2 node + axis) of each unknown
    indptr, indices : CSR (= CSC, symmetric) structure of the F x F matrix
    scatter : (nnz, 3 S) sparse map (CSC) from per-spring (Kxx, Kxy, Kyy) to the matrix data
    incidence : (2 N, 2 S) sparse map from per-spring force vectors to dE/dx
    ends : (4, S) flat dof index of (b x, b y, a x, a y) of every spring a -> b (flat 1-D
        gathers are ~10x faster than 2-D fancy indexing of (N, 2) positions)
    template : an F x F CSC matrix with this structure; assembled Hessians are shallow
        copies of it with their own ``data`` (no per-call format checks)
    """
    free: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray
    scatter: sp.csc_matrix
    incidence: sp.csr_matrix
    ends: np.ndarray
    template: sp.csc_matrix

    @property
    def size(self) -> int:
        return len(self.free)


def free_dofs(network: Network) -> np.ndarray:
    """Unknown dofs: all but the anchor node and the y of the anchor-edge node (gauge)."""
    fixed = np.zeros(2 * network.n_nodes, dtype=bool)
    a, s = network.anchor, network.anchor_edge_node
    fixed[[2 * a, 2 * a + 1, 2 * s + 1]] = True
    return np.flatnonzero(~fixed)


def hessian_pattern(network: Network, free: np.ndarray | None = None) -> HessianPattern:
    free = free_dofs(network) if free is None else free
    n = network.n_nodes
    nfull = 2 * n
    S = network.n_springs
    a, b = network.springs[:, 0], network.springs[:, 1]
    # Node-block sparsity first (4 S keys, not 16 S): blocks (aa, ab, ba, bb) per spring.
    rn = np.stack([a, a, b, b], axis=1).reshape(-1)
    cn = np.stack([a, b, a, b], axis=1).reshape(-1)
    ukey, binv = np.unique(rn * n + cn, return_inverse=True)      # sorted by (row, col)
    brow = ukey // n
    bcol = ukey % n
    cnt = np.bincount(brow, minlength=n)
    start = np.concatenate([[0], np.cumsum(cnt)[:-1]])
    k = np.arange(len(ukey)) - start[brow]                          # position in node row
    # Full dof CSR (before removing fixed dofs): dof row 2i+u holds, for each block (i, j)
    # in column order, the entries (2j, 2j+1).
    u = np.array([0, 0, 1, 1])
    v = np.array([0, 1, 0, 1])
    full_idx = (4 * start[brow][:, None] + u * 2 * cnt[brow][:, None] + 2 * k[:, None] + v)
    dof_row = (2 * brow[:, None] + u).reshape(-1)
    dof_col = (2 * bcol[:, None] + v).reshape(-1)
    # full_idx is a bijection onto 0 .. 4 nblocks - 1: its inverse is the sort order
    fi = full_idx.reshape(-1)
    order = np.empty(len(fi), dtype=np.int64)
    order[fi] = np.arange(len(fi))
    red = -np.ones(nfull, dtype=np.int64)
    red[free] = np.arange(len(free))
    keep_sorted = (red[dof_row[order]] >= 0) & (red[dof_col[order]] >= 0)
    compact = -np.ones(4 * len(ukey), dtype=np.int64)
    compact[order[keep_sorted]] = np.arange(int(keep_sorted.sum()))
    f = len(free)
    rows_kept = red[dof_row[order[keep_sorted]]]
    indptr = np.concatenate([[0], np.cumsum(np.bincount(rows_kept, minlength=f))])
    indices = red[dof_col[order[keep_sorted]]].astype(np.int32)
    # Per spring entry (block q of the spring, u, v): data slot, sign, component xx/xy/yy.
    slot = compact.reshape(-1, 4)[binv].reshape(S, 4, 4)            # (spring, block, uv)
    # Built column by column (column c S + e: component c of spring e), so that no sort of
    # the 16 S entries is needed: CSC straight from the arrays.
    sign = np.broadcast_to(np.array([1.0, -1.0, -1.0, 1.0])[None, :], (S, 4))
    per_comp = [slot[:, :, 0], slot[:, :, 1:3].reshape(S, 8), slot[:, :, 3]]
    rows = np.concatenate([q.reshape(-1) for q in per_comp])
    vals = np.concatenate([sign.reshape(-1), np.repeat(sign, 2, axis=1).reshape(-1),
                           sign.reshape(-1)])
    ok = rows >= 0
    counts = np.concatenate([(q >= 0).sum(axis=1) for q in per_comp])    # per column
    cptr = np.concatenate([[0], np.cumsum(counts)])
    nnz_h = len(indices)
    scatter = sp.csc_matrix((vals[ok], rows[ok].astype(np.int32), cptr.astype(np.int64)),
                            shape=(nnz_h, 3 * S))
    # dE/dx: node b gets +f n, node a gets -f n, per axis.
    fr = np.concatenate([2 * b, 2 * b + 1, 2 * a, 2 * a + 1])
    fc = np.concatenate([np.arange(S), S + np.arange(S), np.arange(S), S + np.arange(S)])
    fv = np.concatenate([np.ones(2 * S), -np.ones(2 * S)])
    incidence = sp.csr_matrix((fv, (fr, fc)), shape=(nfull, 2 * S))
    ends = np.ascontiguousarray(np.stack([2 * b, 2 * b + 1, 2 * a, 2 * a + 1]))
    indptr = indptr.astype(np.int32)
    template = sp.csc_matrix((np.zeros(len(indices)), indices, indptr), shape=(f, f))
    return HessianPattern(free=free, indptr=indptr, indices=indices, scatter=scatter,
                          incidence=incidence, ends=ends, template=template)


def hessian(x, network: Network, sc: SpringConstants, pattern: HessianPattern,
            psd: bool = False) -> sp.csc_matrix:
    """Reduced Hessian d2E/dx2 over the free dofs, (F, F) CSC, symmetric."""
    K = spring_hessian_blocks(x, network, sc, psd=psd)          # (S, 2, 2)
    return _assemble(pattern, K[:, 0, 0], K[:, 0, 1], K[:, 1, 1])


def _assemble(pattern: HessianPattern, kxx, kxy, kyy) -> sp.csc_matrix:
    return assemble_blocks(pattern, np.concatenate([kxx, kxy, kyy]))


def evaluate(x, network: Network, sc: SpringConstants, pattern: HessianPattern):
    """Energy, reduced gradient (F,), reduced Hessian, spring lengths (S,) and the full
    gradient (2 N,) at x, from one pass over the springs."""
    st = evaluate_state(x, network, sc, pattern)
    return st.E, st.g, st.H, st.l, st.gfull


class State:
    """Everything the Newton solver needs at one point x, from one pass over the springs.

    E [N mm]; g (F,) reduced gradient; gfull (2 N,); H reduced Hessian (CSC, assembled on
    first use); l (S,) lengths; blocks (3 S,) per-spring Hessian blocks (Kxx | Kxy | Kyy),
    so that H = scatter @ blocks; nx, ny (S,) unit spring directions (0 for zero-length
    springs)."""
    __slots__ = ("E", "g", "gfull", "l", "blocks", "nx", "ny", "_pattern", "_H")

    def __init__(self, E, g, gfull, l, blocks, nx, ny, pattern):
        self.E, self.g, self.gfull, self.l = E, g, gfull, l
        self.blocks, self.nx, self.ny = blocks, nx, ny
        self._pattern, self._H = pattern, None

    @property
    def H(self) -> sp.csc_matrix:
        if self._H is None:
            self._H = assemble_blocks(self._pattern, self.blocks)
        return self._H


def evaluate_state(x, network: Network, sc: SpringConstants, pattern: HessianPattern) -> State:
    """``evaluate`` with the per-spring Hessian blocks and directions (see ``State``)."""
    X = np.ascontiguousarray(x, dtype=float).reshape(-1)
    e = pattern.ends
    dx = X[e[0]] - X[e[2]]
    dy = X[e[1]] - X[e[3]]
    l2 = dx * dx + dy * dy
    l = np.sqrt(l2)
    k, l0 = sc.k, sc.l0
    dl = l - l0
    E = float(0.5 * np.dot(k, dl * dl))
    if l.min() > 0:
        inv = 1.0 / l
        kl = k * l0 * inv                  # k l0 / l
        c = k - kl                         # f / l = k (1 - l0 / l)
        w = kl * inv * inv                 # (k - c) / l^2
        nx, ny = dx * inv, dy * inv
    else:                                  # zero-length springs (links at rest)
        c = _tension_over_length(k, l0, l)
        with np.errstate(divide="ignore", invalid="ignore"):
            w = np.where(l > 0, (k - c) / l2, 0.0)
            nx = np.where(l > 0, dx / l, 0.0)
            ny = np.where(l > 0, dy / l, 0.0)
    gfull = _matvec(pattern.incidence, np.concatenate([c * dx, c * dy]))
    wx = w * dx
    blocks = np.concatenate([wx * dx + c, wx * dy, w * dy * dy + c])
    return State(E, gfull[pattern.free], gfull, l, blocks, nx, ny, pattern)


def assemble_blocks(pattern: HessianPattern, blocks) -> sp.csc_matrix:
    """The reduced Hessian from per-spring blocks (3 S,) = (Kxx | Kxy | Kyy)."""
    H = copy.copy(pattern.template)
    H.data = _matvec(pattern.scatter, blocks)
    return H


def sym_matvec(H: sp.csc_matrix, v: np.ndarray) -> np.ndarray:
    """H @ v for a symmetric CSC matrix H (its CSC arrays are the CSR arrays of H^T = H)."""
    if _csr_matvec is None or H.dtype != np.float64:  # pragma: no cover
        return H @ v
    out = np.zeros(H.shape[0])
    _csr_matvec(H.shape[0], H.shape[1], H.indptr, H.indices, H.data,
                np.ascontiguousarray(v, dtype=float), out)
    return out


def _matvec(A, v: np.ndarray) -> np.ndarray:
    """A @ v for a CSR or CSC matrix A and a float vector v."""
    kernel = _csr_matvec if A.format == "csr" else _csc_matvec if A.format == "csc" else None
    if kernel is None or A.dtype != np.float64:  # pragma: no cover
        return A @ v
    out = np.zeros(A.shape[0])
    kernel(A.shape[0], A.shape[1], A.indptr, A.indices, A.data,
           np.ascontiguousarray(v, dtype=float), out)
    return out


def residuals(x, network: Network, sc: SpringConstants) -> np.ndarray:
    """TRF residuals sqrt(k) (l - l0), one per spring; a zero-length spring gives its two
    components sqrt(k) d, so that 1/2 |r|^2 is its energy and r stays differentiable."""
    d, l = spring_geometry(x, network)
    zero = sc.l0 == 0
    r = np.sqrt(sc.k) * (l - sc.l0)
    return np.concatenate([r[~zero], (np.sqrt(sc.k[zero])[:, None] * d[zero]).ravel()])


def residual_jacobian(x, network: Network, sc: SpringConstants) -> sp.csr_matrix:
    """d residuals / d x over all 2N dofs, sparse CSR (rows as in ``residuals``)."""
    d, l = spring_geometry(x, network)
    zero = sc.l0 == 0
    a, b = network.springs[:, 0], network.springs[:, 1]
    sk = np.sqrt(sc.k)
    nz = ~zero
    with np.errstate(divide="ignore", invalid="ignore"):
        n = np.where(l[:, None] > 0, d / l[:, None], 0.0)
    m1 = int(nz.sum())
    i1 = np.repeat(np.arange(m1), 4)
    an, bn = a[nz], b[nz]
    c1 = np.stack([2 * an, 2 * an + 1, 2 * bn, 2 * bn + 1], axis=1).ravel()
    v1 = (sk[nz, None] * np.concatenate([-n[nz], n[nz]], axis=1)).ravel()
    az, bz = a[zero], b[zero]
    m0 = len(az)
    i0 = m1 + np.repeat(np.arange(2 * m0), 2)
    c0 = np.stack([2 * az, 2 * bz, 2 * az + 1, 2 * bz + 1], axis=1).ravel()
    v0 = (sk[zero, None] * np.array([-1.0, 1.0, -1.0, 1.0])[None, :]).ravel()
    return sp.csr_matrix((np.concatenate([v1, v0]), (np.concatenate([i1, i0]),
                                                     np.concatenate([c1, c0]))),
                         shape=(m1 + 2 * m0, 2 * network.n_nodes))


def spring_forces(x, network: Network, sc: SpringConstants) -> np.ndarray:
    """Tension f = k (l - l0) of every spring [N] (negative: compressed)."""
    _, l = spring_geometry(x, network)
    return sc.k * (l - sc.l0)


def outer_perimeter(x, network: Network) -> float:
    """Length of the outer membrane boundary [mm]."""
    e = network.springs[network.outer_edges]
    d = x[e[:, 1]] - x[e[:, 0]]
    return float(np.sqrt(np.einsum("ij,ij->i", d, d)).sum())
