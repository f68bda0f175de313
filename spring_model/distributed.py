"""MPI-distributed equilibrium solves on PETSc (``mpirun -n N foamsim solve ...``).

Partition: contiguous blocks of module ids, equal in count (a sheet is numbered row-major,
so a block is a band of rows). A rank owns the nodes its modules use first (a node shared
with a lower block goes to the lower rank) and their free dofs: a contiguous range of the
reduced Hessian's rows. It evaluates every spring touching a node it owns (a spring across
two ranks on both; its energy is counted on the rank owning its first node), so the
gradient and the Hessian rows it owns need only the positions of the ghost nodes at the
springs' other ends.

The Newton logic is the fast solver's (``solvers.FastSolver.minimise``) on PETSc objects:
Steihaug's truncated CG on the true reduced Hessian (a distributed AIJ matrix) inside the
trust region measured in spring strain (each rank's largest, then the global max),
preconditioned by one GAMG V-cycle of the PSD model Hessian (rebuilt when the CG gets
long); the same inexact-Newton tolerance and step acceptance. An answer is accepted at
max |dE/dx| <= gtol only if the inertia of a parallel MUMPS LDL^T of the reduced Hessian
(its factor discarded) has no negative and no null pivot: a certified minimum, as in the
serial solver. The gauge is the serial solver's: the anchor pinned, the far node's y held
(``FastSolver``), the answer then rotated into the public gauge and its gradient checked
there; the strain-limiting boundary's active set is iterated as in ``solve_equilibrium``.

A stationary point that fails the certificate is left along negative curvature, as in the
serial solver (LOBPCG preconditioned by the V-cycle; at most ``max_escapes`` per solve). What
the serial solver has and this one does not is refused, never approximated: the gas term
(``[gas] fraction > 0``). Every rank holds the network record and the spring constants
(topology, O(modules)); the Hessian, the GAMG hierarchy, MUMPS's work space and the
vectors are distributed. petsc4py and mpi4py are imported on first use.
"""
from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass

import numpy as np

from . import physics
from .errors import ConvergenceError, InputError
from .layout import check_levels
from .network import LINK, Network, lattice_positions
from .params import Params
from .petsc_linalg import mat_inertia, require_petsc
from .solvers import (AMG_CG_MAXITER, ESCAPE_CURVATURE, ESCAPE_LOBPCG_ITERATIONS,
                      MAX_ESCAPES, EquilibriumResult, _rotate_to_axis, active_set_solve,
                      check_regime, lattice_guess, public_gauge_solve)

AMG_PREFIX = "foamsim_amg_"    # PETSc options of the V-cycle, e.g. -foamsim_amg_pc_gamg_threshold
CERT_PREFIX = "foamsim_cert_"  # ... and of the certificate's MUMPS, -foamsim_cert_mat_mumps_icntl_28
FILL_ROWS = 1 << 16     # rows per batch of matrix values (the batch's values: ~5 MB)
PC_REBUILD_CG = 60      # a CG this long: rebuild the V-cycle at the new x (setup ~ 5-10 CG)
MAX_STRAIN = 0.5        # the trust region's cap, as FastSolver's default


def world():
    """MPI.COMM_WORLD (mpi4py, imported here: before petsc4py, which then shares it)."""
    from mpi4py import MPI
    return MPI.COMM_WORLD


def self_comm():
    """MPI.COMM_SELF: a solve on this process alone, whatever the launcher started (a serial
    caller's large sheet, ``solvers.large_sheet_path``)."""
    from mpi4py import MPI
    return MPI.COMM_SELF


def node_owner(network: Network, size: int) -> np.ndarray:
    """(N,) rank owning each node: module ids in ``size`` contiguous blocks of equal count;
    a node belongs to the lowest block among the modules using it."""
    m = network.n_modules
    if not (isinstance(size, int) and 1 <= size <= m):
        raise InputError(f"{size} MPI ranks for {m} modules: expected 1 to {m} ranks")
    mod_rank = (np.arange(m) * size) // m
    owner = np.full(network.n_nodes, size, dtype=np.int64)
    owner[network.centre] = mod_rank
    np.minimum.at(owner, network.perimeter.ravel(), np.repeat(mod_rank, 6))
    return owner


@dataclass(frozen=True)
class Partition:
    """One rank's share of the reduced problem (arrays over its local nodes: owned first,
    then ghosts).

    nodes : (n,) natural node ids; n_owned nodes of them owned
    spring_ids : (s,) the springs touching an owned node, the n_capped capped ones (not
        links) first; ends (4, s): flat local dofs of (b x, b y, a x, a y); counted (s,):
        its energy counted here
    gindex : (2 n,) global row of each local dof in the reduced system, -1 if held (gauge)
    vpos : (2 n,) position of each local dof in a ghosted vector's local form, -1 if held
    rstart, n_rows : this rank's rows [rstart, rstart + n_rows) of n_free; ghosts : global
        rows of the ghost dofs, in local-form order
    indptr, indices : the owned rows' CSR structure (global columns)
    n_blocks, blk_inv, blk_spring, blk_neg : node blocks (row node, column node) of the owned
        rows, sorted by row node; per spring entry (4 per spring, where the row is owned),
        sorted by block: its block, local spring and sign (-K_e off the diagonal)
    gmap : (nnz,) source of each CSR entry: component c n_blocks + block (c: xx, xy, yy)
    diag_slot : (n_rows,) data slot of each owned row's diagonal entry
    """
    nodes: np.ndarray
    n_owned: int
    spring_ids: np.ndarray
    ends: np.ndarray
    counted: np.ndarray
    n_capped: int
    gindex: np.ndarray
    vpos: np.ndarray
    rstart: int
    n_rows: int
    n_free: int
    ghosts: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray
    n_blocks: int
    blk_inv: np.ndarray
    blk_spring: np.ndarray
    blk_neg: np.ndarray
    gmap: np.ndarray
    diag_slot: np.ndarray


def partition(network: Network, fixed_dofs, rank: int, size: int) -> Partition:
    """Rank ``rank``'s share (``Partition``) with the dofs ``fixed_dofs`` held."""
    owner = node_owner(network, size)
    N = network.n_nodes
    order = np.lexsort((np.arange(N), owner))          # nodes by (owner, id)
    free = np.ones(2 * N, dtype=bool)
    free[np.asarray(fixed_dofs)] = False
    dof_order = (2 * order[:, None] + np.arange(2)).ravel()
    g_of_dof = np.full(2 * N, -1, dtype=np.int64)
    fo = free[dof_order]
    g_of_dof[dof_order[fo]] = np.arange(int(fo.sum()))
    n_free = int(fo.sum())
    counts = np.bincount(owner[dof_order[fo] // 2], minlength=size)
    rstart = int(counts[:rank].sum())
    n_rows = int(counts[rank])

    own = owner == rank
    a, b = network.springs[:, 0], network.springs[:, 1]
    touch = own[a] | own[b]
    link = network.kind == LINK
    capped = np.flatnonzero(touch & ~link)               # capped first: views, not copies
    sid = np.concatenate([capped, np.flatnonzero(touch & link)])
    n_capped = len(capped)
    del touch, link, capped
    owned_nodes = np.flatnonzero(own)
    ends_nat = np.concatenate([a[sid], b[sid]])
    ghost_nodes = np.setdiff1d(ends_nat, owned_nodes)
    nodes = np.concatenate([owned_nodes, ghost_nodes])
    local = np.full(N, -1, dtype=np.int64)
    local[nodes] = np.arange(len(nodes))
    la, lb = local[a[sid]], local[b[sid]]
    ends = np.stack([2 * lb, 2 * lb + 1, 2 * la, 2 * la + 1])
    dofs = (2 * nodes[:, None] + np.arange(2)).ravel()
    gindex = g_of_dof[dofs]
    n_own_dofs = 2 * len(owned_nodes)
    vpos = np.full(len(dofs), -1, dtype=np.int64)
    ow = np.flatnonzero(gindex[:n_own_dofs] >= 0)
    vpos[ow] = gindex[ow] - rstart
    gh = n_own_dofs + np.flatnonzero(gindex[n_own_dofs:] >= 0)
    vpos[gh] = n_rows + np.arange(len(gh))
    ghosts = gindex[gh]

    # Node blocks of the owned rows: (a a +), (a b -), (b a -), (b b +) of each spring's K_e,
    # one per (row node, column node) pair (entries of 4 s springs, never of 16 s dofs).
    s_loc = len(sid)
    n_own = len(owned_nodes)
    ent = np.concatenate([la, la, lb, lb])
    ent = np.flatnonzero(ent < n_own).astype(np.int64)       # rows owned here
    grp, spr = ent // s_loc, ent % s_loc
    R = np.where(grp < 2, la[spr], lb[spr])
    C = np.where((grp == 0) | (grp == 2), la[spr], lb[spr])
    rank_of = np.empty(N, dtype=np.int64)
    rank_of[order] = np.arange(N)
    ublk, blk_inv = np.unique(R * N + rank_of[nodes[C]], return_inverse=True)
    del R, C
    by_blk = np.argsort(blk_inv, kind="stable")  # entries by block: a row range's entries
    blk_inv, grp, spr = blk_inv[by_blk], grp[by_blk], spr[by_blk]   # are contiguous
    del by_blk
    nb = len(ublk)
    bR = ublk // N                                   # local row node, blocks sorted by it
    bC = order[ublk % N]                             # natural column node, then by its rank
    del ublk
    gr = g_of_dof[2 * nodes[bR][:, None] + np.arange(2)]     # (nb, 2) global rows, -1 held
    gc = g_of_dof[2 * bC[:, None] + np.arange(2)]            # (nb, 2) global columns
    # CSR in place: row (R, i) holds, for its blocks in order, the free columns (C, 0), (C, 1)
    # (sorted, as the nodes' global rank orders their dofs)
    fc = gc >= 0
    nfc = fc.sum(axis=1)
    first = np.searchsorted(bR, np.arange(n_own))
    cum = np.concatenate([[0], np.cumsum(nfc)])
    off = cum[:-1] - cum[first[bR]]                  # columns before block b in its row
    rowlen = np.zeros(n_rows, dtype=np.int64)
    own_g = g_of_dof[2 * owned_nodes[:, None] + np.arange(2)]  # (n_own, 2)
    tot = cum[np.append(first[1:], nb)] - cum[first]           # columns per row node
    ok = own_g >= 0
    rowlen[own_g[ok] - rstart] = np.broadcast_to(tot[:, None], own_g.shape)[ok]
    indptr = np.concatenate([[0], np.cumsum(rowlen)])
    nnz = int(indptr[-1])
    it = np.int32 if max(n_free, nnz) < 2 ** 31 else np.int64
    small = np.int32 if 3 * nb < 2 ** 31 else np.int64
    indices = np.empty(nnz, dtype=it)
    gmap = np.empty(nnz, dtype=small)
    for i in range(2):
        bi = np.flatnonzero(gr[:, i] >= 0)
        pos = indptr[gr[bi, i] - rstart] + off[bi]
        for j in range(2):
            sel = fc[bi, j]
            p = pos[sel] + (fc[bi[sel], 0] if j == 1 else 0)
            indices[p] = gc[bi[sel], j]
            gmap[p] = (i + j) * nb + bi[sel]          # component xx | xy | yy of block b
    diag = np.flatnonzero(indices == np.repeat(np.arange(rstart, rstart + n_rows), rowlen))
    return Partition(
        nodes=nodes, n_owned=n_own, spring_ids=sid, ends=ends,
        counted=own[a[sid]], n_capped=n_capped, gindex=gindex, vpos=vpos,
        rstart=rstart, n_rows=n_rows, n_free=n_free, ghosts=ghosts.astype(it),
        indptr=indptr.astype(it), indices=indices, n_blocks=nb,
        blk_inv=blk_inv.astype(small), blk_spring=spr.astype(small), blk_neg=(grp == 1) | (grp == 2),
        gmap=gmap, diag_slot=diag)


def _release_free_memory() -> None:
    """Return the C heap's free memory to the system (glibc ``malloc_trim``): the
    partition's temporaries, ~3x its arrays, otherwise stay in the process's RSS (measured:
    +0.6 GB at 1e5 modules on one rank). A no-op where glibc is absent."""
    try:
        import ctypes
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def block_sums(pt: Partition, blocks: np.ndarray, b0: int = 0, b1: int | None = None,
               e0: int = 0, e1: int | None = None) -> np.ndarray:
    """(3, b1 - b0) the local springs' Hessian blocks (3 s,) = (Kxx | Kxy | Kyy) summed per
    node block b0 <= b < b1 of the owned rows (default all), from the spring entries
    e0 <= e < e1 (those of these blocks: ``pt.blk_inv`` is sorted)."""
    s = len(pt.spring_ids)
    b1 = pt.n_blocks if b1 is None else b1
    sl = slice(e0, len(pt.blk_inv) if e1 is None else e1)
    inv = pt.blk_inv[sl] - b0
    sums = np.empty((3, b1 - b0))
    for c in range(3):
        v = blocks[c * s:(c + 1) * s][pt.blk_spring[sl]]
        np.negative(v, out=v, where=pt.blk_neg[sl])
        sums[c] = np.bincount(inv, weights=v, minlength=b1 - b0)
    return sums


def hessian_data(pt: Partition, blocks: np.ndarray) -> np.ndarray:
    """The owned rows' CSR data (``pt.indptr``, ``pt.indices``) from the local springs'
    Hessian blocks (3 s,): ``block_sums`` gathered (the whole matrix at once: for tests;
    the solver fills its matrices by row batches, ``DistributedSolver.matrix``)."""
    return block_sums(pt, blocks).ravel()[pt.gmap]


class _State:
    """One point x of the distributed problem: E (global), g (PETSc Vec, owned rows), l, the
    per-spring geometry and Hessian blocks (3 s,) over the local springs."""
    __slots__ = ("X", "E", "g", "l", "dx", "dy", "c", "blocks")


class DistributedSolver:
    """Newton workspace for one network on ``comm`` (module docstring)."""

    def __init__(self, network: Network, comm=None, max_strain: float = MAX_STRAIN,
                 max_escapes: int = MAX_ESCAPES):
        self.PETSc = require_petsc()
        self.comm = world() if comm is None else comm
        self.network = network
        self.max_strain = max_strain
        self.max_escapes = max_escapes
        self.saddle_escapes = 0
        # the serial fast solver's internal gauge (its docstring): anchor and far node's y
        ref = lattice_positions(network, 1.0)
        a = network.anchor
        self.far = int(np.argmax(np.linalg.norm(ref - ref[a], axis=1)))
        fixed = [2 * a, 2 * a + 1, 2 * self.far + 1]
        self.part = partition(network, fixed, self.comm.rank, self.comm.size)
        _release_free_memory()
        pt = self.part
        from mpi4py import MPI
        if not self.comm.allreduce(len(pt.diag_slot) == pt.n_rows, op=MPI.LAND):
            raise InputError("a free node without springs: the reduced Hessian is singular")
        self._vec = self.PETSc.Vec().createGhost(pt.ghosts, size=(pt.n_rows, pt.n_free),
                                                 comm=self.comm)
        self._near_null = self._rigid_motions(ref)
        self._mats = {}
        self.cg_iterations = 0
        self.pc_setups = 0
        self.certificates = 0
        self.certificate_seconds = 0.0     # in positive_definite (the MUMPS inertia)

    # -- vectors -----------------------------------------------------------------------
    def new_vec(self):
        v = self._vec.duplicate()
        v.set(0.0)
        return v

    def _local(self, v) -> np.ndarray:
        """v at every local dof (2 n,): owned and ghost values, 0 at held dofs."""
        v.ghostUpdate(addv=self.PETSc.InsertMode.INSERT, mode=self.PETSc.ScatterMode.FORWARD)
        with v.localForm() as lf:
            arr = lf.getArray(readonly=True)
            ext = np.empty(len(arr) + 1)
            ext[:-1] = arr
            ext[-1] = 0.0
        return ext[self.part.vpos]           # vpos -1 (held) reads the trailing 0

    def _rigid_motions(self, ref):
        """x, y translations and the rotation about the anchor on the owned rows,
        orthonormalised (GAMG's near null space)."""
        pt = self.part
        own = np.flatnonzero(pt.gindex[:2 * pt.n_owned] >= 0)
        node = pt.nodes[own // 2]
        comp = own % 2
        rel = ref[node] - ref[self.network.anchor]
        cols = [np.where(comp == 0, 1.0, 0.0), np.where(comp == 1, 1.0, 0.0),
                np.where(comp == 0, -rel[:, 1], rel[:, 0])]
        rows = pt.gindex[own] - pt.rstart
        vecs = []
        for c in cols:
            v = self.PETSc.Vec().createMPI((pt.n_rows, pt.n_free), comm=self.comm)
            arr = np.zeros(pt.n_rows)
            arr[rows] = c
            v.setArray(arr)
            for w in vecs:                       # Gram-Schmidt, global dots
                v.axpy(-v.dot(w), w)
            v.scale(1.0 / v.norm())
            vecs.append(v)
        return vecs

    # -- physics on the local springs ---------------------------------------------------
    def evaluate(self, X, k, l0) -> _State:
        # in place where it costs nothing (the same arithmetic, in the same order): a few
        # spring-sized temporaries alive at a time, not ~15 (the peak memory at 1e6 modules)
        pt = self.part
        e = pt.ends
        dx = X[e[0]]
        dx -= X[e[2]]
        dy = X[e[1]]
        dy -= X[e[3]]
        l = dx * dx
        l += dy * dy
        np.sqrt(l, out=l)
        dl = l - l0
        E = self.comm.allreduce(float(0.5 * np.dot(k[pt.counted], (dl * dl)[pt.counted])))
        del dl
        if len(l) == 0 or l.min() > 0:
            inv = 1.0 / l
            w = k * l0
            w *= inv                       # k l0 / l
            c = k - w                      # f / l = k (1 - l0 / l)
            w *= inv
            w *= inv                       # (k - c) / l^2
            del inv
        else:                              # zero-length springs (links at rest)
            c = physics._tension_over_length(k, l0, l)
            with np.errstate(divide="ignore", invalid="ignore"):
                w = np.where(l > 0, (k - c) / (l * l), 0.0)
        n, s = len(X), len(l)
        f = c * dx
        gl = np.bincount(e[0], f, n)
        gl -= np.bincount(e[2], f, n)
        np.multiply(c, dy, out=f)
        gl += np.bincount(e[1], f, n)
        gl -= np.bincount(e[3], f, n)
        g = self.PETSc.Vec().createMPI((pt.n_rows, pt.n_free), comm=self.comm)
        own = np.flatnonzero(pt.gindex[:2 * pt.n_owned] >= 0)
        arr = np.empty(pt.n_rows)
        arr[pt.vpos[own]] = gl[own]
        g.setArray(arr)
        del gl
        blocks = np.empty(3 * s)           # (wx dx + c | wx dy | w dy dy + c), wx = w dx
        np.multiply(w, dx, out=f)
        np.multiply(f, dx, out=blocks[:s])
        blocks[:s] += c
        np.multiply(f, dy, out=blocks[s:2 * s])
        np.multiply(w, dy, out=blocks[2 * s:])
        blocks[2 * s:] *= dy
        blocks[2 * s:] += c
        del f, w
        st = _State()
        st.X, st.E, st.g, st.l, st.dx, st.dy, st.c, st.blocks = X, E, g, l, dx, dy, c, blocks
        return st

    def _psd_blocks(self, st: _State, k) -> np.ndarray:
        """The PSD model's blocks: compressed springs' transverse stiffness clamped at 0
        (built in place, as ``evaluate``)."""
        c = np.maximum(st.c, 0.0)
        pos = st.l > 0
        w = k - c
        l2 = st.l * st.l
        np.divide(w, l2, out=w, where=pos)
        w[~pos] = 0.0                      # (k - c) / l^2, 0 at zero length
        del pos
        s = len(c)
        blocks = np.empty(3 * s)
        np.multiply(w, st.dx, out=l2)      # wx
        np.multiply(l2, st.dx, out=blocks[:s])
        blocks[:s] += c
        np.multiply(l2, st.dy, out=blocks[s:2 * s])
        np.multiply(w, st.dy, out=blocks[2 * s:])
        blocks[2 * s:] *= st.dy
        blocks[2 * s:] += c
        return blocks

    def matrix(self, blocks, role: str = "H"):
        """The reduced Hessian (distributed AIJ) from local spring blocks (3 s,), in the
        workspace's matrix for ``role`` ("H": the Hessian; "P": the V-cycle's PSD model; the
        workspace owns both, see ``release``). Each is preallocated once from the CSR
        pattern, which never changes, and refilled by batches of FILL_ROWS rows, each from
        its own node blocks' sums: no array of the matrix's size exists outside PETSc."""
        pt = self.part
        PETSc = self.PETSc
        it = PETSc.IntType
        nb = pt.n_blocks
        A = self._mats.get(role)
        if A is None:
            A = PETSc.Mat().createAIJ(size=((pt.n_rows, pt.n_free), (pt.n_rows, pt.n_free)),
                                      csr=(pt.indptr.astype(it), pt.indices.astype(it)),
                                      comm=self.comm)
            A.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, True)
            self._mats[role] = A
        for r0 in range(0, pt.n_rows, FILL_ROWS):
            r1 = min(r0 + FILL_ROWS, pt.n_rows)
            p0, p1 = int(pt.indptr[r0]), int(pt.indptr[r1])
            if p1 == p0:
                continue
            comp, blk = np.divmod(pt.gmap[p0:p1].astype(np.int64), nb)
            b0, b1 = int(blk.min()), int(blk.max()) + 1    # the rows' blocks (sorted by row)
            e0, e1 = (int(e) for e in np.searchsorted(      # (its dtype: no cast of blk_inv)
                pt.blk_inv, np.array([b0, b1], dtype=pt.blk_inv.dtype)))
            v = block_sums(pt, blocks, b0, b1, e0, e1)[comp, blk - b0]
            A.setValuesIJV((pt.indptr[r0:r1 + 1] - p0).astype(it, copy=False),
                           pt.indices[p0:p1].astype(it, copy=False), v,
                           rowmap=np.arange(pt.rstart + r0, pt.rstart + r1, dtype=it))
        A.assemble()
        _release_free_memory()
        A.setOption(PETSc.Mat.Option.SYMMETRIC, True)
        return A

    def release(self, role: str) -> None:
        """Free the workspace's matrix for ``role`` (made again by the next ``matrix``)."""
        A = self._mats.pop(role, None)
        if A is not None:
            A.destroy()

    def amg(self, st: _State, k):
        """One GAMG V-cycle of the slightly shifted PSD model at st (a preconditioner)."""
        PETSc = self.PETSc
        A = self.matrix(self._psd_blocks(st, k), role="P")
        d = A.getDiagonal()
        A.shift(1e-8 * (d.norm(PETSc.NormType.NORM_1) / max(self.part.n_free, 1) or 1.0))
        d.destroy()
        A.setNearNullSpace(PETSc.NullSpace().create(vectors=self._near_null, comm=self.comm))
        pc = PETSc.PC().create(comm=self.comm)
        pc.setOperators(A)
        pc.setOptionsPrefix(AMG_PREFIX)
        pc.setType("gamg")
        pc.setFromOptions()
        pc.setUp()
        self.pc_setups += 1
        return pc

    def positive_definite(self, H) -> bool:
        """No negative and no null pivot in a parallel MUMPS LDL^T of H (factor discarded):
        H is positive definite (Sylvester's law of inertia; ``petsc_linalg.mat_inertia``)."""
        self.certificates += 1
        t0 = time.perf_counter()
        neg, zero, _ = mat_inertia(H, CERT_PREFIX)
        self.certificate_seconds += time.perf_counter() - t0
        return neg == 0 and zero == 0

    # -- the trust region in spring strain ----------------------------------------------
    # (every CG iteration: in place, on the capped springs as a leading slice)
    def _change(self, vl) -> np.ndarray:
        """Change (2, c) (x; y) of the local capped springs' vectors for local dof values vl."""
        e, c = self.part.ends, self.part.n_capped
        out = np.empty((2, c))
        for i in range(2):
            np.take(vl, e[i, :c], out=out[i])
            out[i] -= vl[e[i + 2, :c]]
        return out

    def _inv_l2(self, l) -> np.ndarray:
        """1 / l^2 of the local capped springs."""
        lc = l[:self.part.n_capped]
        return 1.0 / (lc * lc)

    def _strain(self, l, a, inv_l2=None) -> float:
        """max |a| / l over the capped springs (a: their changes (2, c)), on every rank."""
        inv_l2 = self._inv_l2(l) if inv_l2 is None else inv_l2
        if len(inv_l2):
            q = a[0] * a[0]
            q += a[1] * a[1]
            q *= inv_l2
            loc = math.sqrt(float(q.max()))
        else:
            loc = 0.0
        return self.comm.allreduce(loc, op=self._max())

    def _to_boundary(self, l, a, b, delta: float) -> float:
        """Largest tau >= 0 with strain(p + tau d) <= delta (a, b: changes of p and d)."""
        lc = l[:self.part.n_capped]
        bb = b[0] * b[0] + b[1] * b[1]
        ab = a[0] * b[0] + a[1] * b[1]
        aa = a[0] * a[0] + a[1] * a[1]
        ok = bb > 0
        disc = np.maximum(ab[ok] ** 2 - bb[ok] * (aa[ok] - (delta * lc[ok]) ** 2), 0.0)
        tau = (-ab[ok] + np.sqrt(disc)) / bb[ok]
        t = self.comm.allreduce(float(tau.min()) if len(tau) else math.inf, op=self._min())
        return max(t, 0.0) if math.isfinite(t) else 0.0

    def _max(self):
        from mpi4py import MPI
        return MPI.MAX

    def _min(self):
        from mpi4py import MPI
        return MPI.MIN

    def _steihaug(self, H, g, l, delta: float, rtol: float, pc, maxiter: int):
        """Steihaug-Toint truncated preconditioned CG (``FastSolver._steihaug``) on PETSc
        vectors. Returns (p, status)."""
        p, r, z, d, Hd = (self.new_vec() for _ in range(5))
        g.copy(r)
        r.scale(-1.0)
        pc.apply(r, z)
        z.copy(d)
        rz = r.dot(z)
        gn = g.norm()
        a = np.zeros((2, self.part.n_capped))
        a_new = np.empty_like(a)                 # a + alpha b, swapped with a when taken
        inv_l2 = self._inv_l2(l)
        try:
            for _ in range(maxiter):
                self.cg_iterations += 1
                H.mult(d, Hd)
                dHd = d.dot(Hd)
                b = self._change(self._local(d))
                if dHd <= 0:
                    p.axpy(self._to_boundary(l, a, b, delta), d)
                    return p.copy(), "boundary"
                alpha = rz / dHd
                np.multiply(b, alpha, out=a_new)
                a_new += a
                if self._strain(l, a_new, inv_l2) > delta:
                    p.axpy(self._to_boundary(l, a, b, delta), d)
                    return p.copy(), "boundary"
                p.axpy(alpha, d)
                a, a_new = a_new, a
                r.axpy(-alpha, Hd)
                if r.norm() <= rtol * gn:
                    return p.copy(), "interior"
                pc.apply(r, z)
                rz_new = r.dot(z)
                d.aypx(rz_new / rz, z)
                rz = rz_new
            return p.copy(), "no convergence"
        finally:
            for v in (p, r, z, d, Hd):
                v.destroy()

    # -- Newton -------------------------------------------------------------------------
    def minimise(self, x0, sc: physics.SpringConstants, gtol: float, max_iterations: int):
        """Trust-region Newton from x0 (N, 2, internal gauge) at the spring constants sc.
        Returns (x (N, 2) on every rank, E, iterations, energy history)."""
        if sc.gas is not None:
            raise InputError("distributed solve with a gas term: not distributed; expected "
                             "[gas] fraction = 0, or a serial solve")
        pt = self.part
        k, l0 = sc.k[pt.spring_ids], sc.l0[pt.spring_ids]
        X0 = np.ascontiguousarray(x0[pt.nodes], dtype=float).reshape(-1)
        st = self.evaluate(X0, k, l0)
        history = [st.E]
        delta = self.max_strain
        pc = None
        last_cg, stale = 0, False
        escapes = 0
        eps = np.finfo(float).eps
        maxiter = AMG_CG_MAXITER
        try:
            for it in range(max_iterations + 1):
                gnorm = st.g.norm(self.PETSc.NormType.NORM_INFINITY)
                if gnorm <= gtol:
                    if pc is not None:           # the V-cycle's memory, before MUMPS's
                        pc.destroy()
                    pc = None
                    self.release("P")
                    H = self.matrix(st.blocks)   # (trims the heap, before MUMPS)
                    ok = self.positive_definite(H)
                    if ok:
                        return self._gather(st.X), st.E, it, tuple(history)
                    esc = (self._escape(st, k, l0) if escapes < self.max_escapes
                           and it < max_iterations else None)
                    if esc is None:
                        more = (f" (still a saddle after {escapes} escapes, the cap)"
                                if escapes >= self.max_escapes > 0 else
                                f" ({escapes} saddle escapes before)" if escapes else "")
                        raise ConvergenceError(
                            f"stationary point after {it} Newton steps (max |dE/dx| = "
                            f"{gnorm:.2e} N) is not a minimum: the reduced Hessian is not "
                            "positive definite (a saddle, or a floppy mechanism such as a "
                            "module held by a single shared node)" + more)
                    escapes += 1
                    self.saddle_escapes += 1
                    st.g.destroy()
                    st = esc
                    history.append(st.E)
                    delta, stale, last_cg = self.max_strain, False, 0
                    continue
                if it == max_iterations:
                    break
                if pc is None or stale or last_cg >= PC_REBUILD_CG:
                    if pc is not None:
                        pc.destroy()
                    pc = None                    # (never a destroyed pc if amg raises)
                    pc = self.amg(st, k)
                    stale = False
                H = self.matrix(st.blocks)          # the workspace's; refilled per step
                for _ in range(80):
                    c0 = self.cg_iterations
                    p, status = self._steihaug(H, st.g, st.l, delta,
                                               _cg_rtol(st.g.norm(), gnorm, gtol), pc,
                                               maxiter)
                    last_cg = self.cg_iterations - c0
                    stale = status == "no convergence"
                    Hp = p.duplicate()
                    H.mult(p, Hp)
                    pred = -(st.g.dot(p) + 0.5 * p.dot(Hp))
                    Hp.destroy()
                    pl = self._local(p)
                    Y = st.X + pl
                    sy = self.evaluate(Y, k, l0)
                    noise = 1e3 * eps * abs(st.E)
                    if pred <= noise or abs(st.E - sy.E) <= noise:
                        if (sy.E <= st.E + noise and sy.g.norm(
                                self.PETSc.NormType.NORM_INFINITY) < gnorm):
                            p.destroy()
                            break
                        rho = -1.0
                    else:
                        rho = (st.E - sy.E) / pred
                    if rho > 1e-4:
                        if rho > 0.75 and status == "boundary":
                            delta = min(2 * delta, self.max_strain)
                        elif rho < 0.25:
                            delta *= 0.25
                        p.destroy()
                        break
                    delta = 0.25 * self._strain(st.l, self._change(pl))
                    p.destroy()
                    sy.g.destroy()
                    if delta < 1e-12:
                        raise ConvergenceError(f"the trust region collapsed at Newton step "
                                               f"{it} (max |dE/dx| = {gnorm:.2e} N)")
                else:
                    raise ConvergenceError(f"no acceptable step at Newton step {it} "
                                           f"(max |dE/dx| = {gnorm:.2e} N)")
                st.g.destroy()
                st = sy
                history.append(st.E)
            raise ConvergenceError(f"no convergence in {max_iterations} Newton steps "
                                   f"(max |dE/dx| = {gnorm:.2e} N > gtol = {gtol:g} N)")
        finally:
            if pc is not None:
                pc.destroy()

    # -- saddles -------------------------------------------------------------------------
    def negative_curvature(self, st: _State, k):
        """A unit direction v (PETSc Vec) with v.H v < ESCAPE_CURVATURE max(diag H), and its
        Rayleigh quotient; None if none is found. LOBPCG with one vector (Rayleigh-Ritz on
        x, the preconditioned residual and the last step), preconditioned by the V-cycle of
        the PSD model (which exceeds H by the compressed springs' transverse terms), from a
        seeded random start, as ``FastSolver._negative_curvature`` on large networks."""
        import scipy.linalg as sla
        H = self.matrix(st.blocks)
        pc = self.amg(st, k)
        vecs = []
        try:
            diag = H.getDiagonal()
            thr = ESCAPE_CURVATURE * diag.norm(self.PETSc.NormType.NORM_INFINITY)
            diag.destroy()
            x = self.new_vec()
            rng = np.random.default_rng([0, self.comm.rank])
            x.setArray(rng.standard_normal(self.part.n_rows))
            x.scale(1.0 / x.norm())
            Hx, w, p = self.new_vec(), self.new_vec(), None
            vecs += [x, Hx, w]
            rho = math.inf
            for _ in range(ESCAPE_LOBPCG_ITERATIONS):
                H.mult(x, Hx)
                rho = x.dot(Hx)
                if rho < thr:
                    break
                Hx.axpy(-rho, x)                 # the residual
                pc.apply(Hx, w)
                basis = [x, w] + ([p] if p is not None else [])
                Q = []                           # orthonormal (global dots), tiny dropped
                for b in basis:
                    q = b.copy()
                    for u in Q:
                        q.axpy(-q.dot(u), u)
                    nq = q.norm()
                    if nq > 1e-10:
                        q.scale(1.0 / nq)
                        Q.append(q)
                    else:
                        q.destroy()
                HQ = []
                for q in Q:
                    t = q.duplicate()
                    H.mult(q, t)
                    HQ.append(t)
                G = np.array([[a.dot(b) for b in HQ] for a in Q])
                _, V = sla.eigh(0.5 * (G + G.T))
                c = V[:, 0]
                xn = self.new_vec()
                for cj, q in zip(c, Q):
                    xn.axpy(float(cj), q)
                if p is not None:
                    p.destroy()
                p = xn.copy()
                p.axpy(-xn.dot(x), x)            # the step: xn minus its part along x
                x.destroy()
                x = xn
                x.scale(1.0 / x.norm())
                vecs[0] = x
                for v in Q + HQ:
                    v.destroy()
            if p is not None:
                p.destroy()
            if not rho < thr:
                return None
            return x.copy(), rho
        finally:
            for v in vecs:
                v.destroy()
            pc.destroy()

    def _escape(self, st: _State, k, l0):
        """A step out of the saddle ``st`` along negative curvature, of either sign, inside
        the strain trust region, halved until the energy falls beyond its round-off and by at
        least 1e-4 of the model's prediction (``FastSolver._escape``); the new state or None."""
        nc = self.negative_curvature(st, k)
        if nc is None:
            return None
        v, q = nc
        try:
            if st.g.dot(v) > 0:
                v.scale(-1.0)
            vl = self._local(v)
            b = self._change(vl)
            tau = self._to_boundary(st.l, np.zeros_like(b), b, self.max_strain)
            gv = st.g.dot(v)
            vmax = v.norm(self.PETSc.NormType.NORM_INFINITY)
            lmin = self.comm.allreduce(float(st.l.min()) if len(st.l) else math.inf,
                                       op=self._min())
            noise = 1e3 * np.finfo(float).eps * abs(st.E)
            for _ in range(60):
                best = None
                for sgn in (1.0, -1.0):
                    pred = -(sgn * tau * gv + 0.5 * q * tau * tau)
                    sy = self.evaluate(st.X + sgn * tau * vl, k, l0)
                    if sy.E < st.E - noise and st.E - sy.E >= 1e-4 * pred and (
                            best is None or sy.E < best.E):
                        if best is not None:
                            best.g.destroy()
                        best = sy
                    else:
                        sy.g.destroy()
                if best is not None:
                    return best
                tau *= 0.5
                if tau * vmax < 1e-12 * lmin:
                    break
            return None
        finally:
            v.destroy()

    def _gather(self, X) -> np.ndarray:
        """The owned nodes' positions from every rank: x (N, 2) on every rank."""
        pt = self.part
        own = pt.nodes[:pt.n_owned]
        parts = self.comm.allgather((own, X[:2 * pt.n_owned].reshape(-1, 2)))
        x = np.empty((self.network.n_nodes, 2))
        for ids, pos in parts:
            x[ids] = pos
        return x


def _cg_rtol(g2: float, gnorm: float, gtol: float) -> float:
    """``FastSolver._cg_rtol`` with |g|_2 given (a global norm)."""
    return max(min(1e-2, gnorm), min(0.1 * gtol / g2, 1e-2))


def check_supported(params: Params) -> None:
    """InputError unless the distributed solver has every term ``params`` switches on."""
    if params.gas.fraction > 0:
        raise InputError(f"distributed solve with [gas] fraction = {params.gas.fraction:g}: "
                         "the gas term is not distributed; expected fraction = 0, or a "
                         "serial solve")


def solve_equilibrium_distributed(network: Network, levels, params: Params, x0=None, *,
                                  workspace: DistributedSolver | None = None,
                                  comm=None) -> EquilibriumResult:
    """``solvers.solve_equilibrium`` (its contract: gtol on the public gauge's gradient, a
    certified minimum, the boundary's active set) on every rank of ``comm``: a collective
    call; every rank returns the same result (solver "petsc")."""
    levels = check_levels(levels, network.n_modules)
    check_supported(params)
    ws = DistributedSolver(network, comm) if workspace is None else workspace
    if ws.network is not network:
        raise InputError("workspace was built for another network")
    x0 = lattice_guess(network, levels, params) if x0 is None else np.asarray(x0, dtype=float)
    if x0.shape != (network.n_nodes, 2) or not np.isfinite(x0).all():
        raise InputError(f"x0 has shape {x0.shape} or non-finite values; expected finite "
                         f"({network.n_nodes}, 2)")
    gtol, itmax = params.solver.gtol, params.solver.max_iterations
    free_pub = physics.free_dofs(network)
    t0 = time.perf_counter()
    esc0 = ws.saddle_escapes

    def solve_at(sc, x):
        def minimise(xi, tol):
            xi, E, it, hist = ws.minimise(xi, sc, tol, itmax)
            return xi, E, it, None, hist
        return public_gauge_solve(
            minimise, network, x, ws.far, gtol,
            lambda x, rot, _: physics.gradient(x, network, sc).reshape(-1)[free_pub])

    x, E, iters, g, hist, active, per, sc = active_set_solve(
        network, levels, params, _rotate_to_axis(x0, network.anchor, network.anchor_edge_node),
        False, solve_at)
    seconds = time.perf_counter() - t0
    gnorm = float(np.abs(g).max()) if len(g) else 0.0
    if gnorm > gtol:
        raise ConvergenceError(f"petsc stopped with max |dE/dx| = {gnorm:.2e} N > gtol = "
                               f"{gtol:g} N")
    ok, msgs = check_regime(x, network, params)
    if not ok:
        warnings.warn("equilibrium outside the model's regime: " + "; ".join(msgs),
                      RuntimeWarning, stacklevel=2)
    x.setflags(write=False)
    return EquilibriumResult(x=x, energy=physics.energy(x, network, sc), converged=True,
                             in_regime=ok, regime_messages=msgs, iterations=iters,
                             seconds=seconds, gradient_norm=gnorm, solver="petsc",
                             boundary_active=active, perimeter=per, energy_history=hist,
                             saddle_escapes=ws.saddle_escapes - esc0)
