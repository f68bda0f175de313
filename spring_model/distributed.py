"""MPI-distributed equilibrium solves on PETSc (``mpirun -n N foamsim solve ...``).

Partition: contiguous blocks of module ids, equal in count (a sheet is numbered row-major,
so a block is a band of rows). A rank owns the nodes its modules use first (a node shared
with a lower block goes to the lower rank) and their free dofs: a contiguous range of the
reduced Hessian's rows. It evaluates every spring touching a node it owns (a spring across
two ranks on both; its energy is counted on the rank owning its first node), so the
gradient and the Hessian rows it owns need only the positions of the ghost nodes at the
springs' other ends.

The Newton method is ``newton.minimise``, written once for every backend; this module is
its PETSc backend: vectors are numpy arrays of a rank's owned rows, reductions are MPI
allreduces, the Hessian and the PSD model are distributed AIJ matrices filled from the
local springs' blocks, the preconditioner is one GAMG V-cycle of the (shifted) PSD model
(rebuilt when a CG gets long), and a matrix is positive definite when the inertia of a
parallel MUMPS LDL^T (its factor discarded) has no negative and no null pivot. The steps
are solved to ``newton.cg_rtol``, so every rank count and the SciPy backend follow one
Newton path and return one answer.

The per-module terms (the pneumatic module's air and core, the spring model's gas) are
evaluated on every rank owning one of a module's nodes, their 14 x 14 blocks added to the
owned rows (the pattern then holds every pair of a module's nodes). Every rank
holds the network record and the spring constants (topology, O(modules)); the Hessian,
the GAMG hierarchy, MUMPS's work space and the vectors are distributed. petsc4py and mpi4py are imported on first use.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from . import newton, physics
from .errors import InputError
from .gauge import far_node, internal_fixed_dofs, to_internal
from .network import LINK, Network, lattice_positions
from .params import Params
from .petsc_linalg import mat_inertia, require_petsc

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
    caller's large sheet, ``equilibrium.large_sheet_path``)."""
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
    mod_ids : (m,) the modules with a node owned here (built ``modules=True``; else empty):
        their per-module term is evaluated here; mod_nodes (m, 7) their nodes (local, the
        ``physics.module_nodes`` order); mod_counted (m,) its energy counted here (the
        centre's owner)
    mod_slot, mod_src : the per-module blocks' entries in the owned rows, sorted by slot:
        CSR data slot and index into the local blocks (m, 14, 14) flattened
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
    mod_ids: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int64))
    mod_nodes: np.ndarray = dataclasses.field(
        default_factory=lambda: np.zeros((0, 7), np.int64))
    mod_counted: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, bool))
    mod_slot: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int64))
    mod_src: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int64))


def partition(network: Network, fixed_dofs, rank: int, size: int,
              modules: bool = False) -> Partition:
    """Rank ``rank``'s share (``Partition``) with the dofs ``fixed_dofs`` held; ``modules``:
    with every pair of each touching module's 7 nodes in the pattern (a per-module term)."""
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
    mn = physics.module_nodes(network) if modules else np.zeros((0, 7), dtype=np.int64)
    mids = np.flatnonzero(own[mn].any(axis=1)) if modules else np.zeros(0, dtype=np.int64)
    if modules:
        ends_nat = np.concatenate([ends_nat, mn[mids].ravel()])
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
    skey = R * N + rank_of[nodes[C]]
    del R, C
    lmod = local[mn[mids]]                                   # (m, 7) local nodes
    if modules:   # module m, rows (j, u) owned here, columns (k, v): its 7 x 7 node pairs
        mr = np.broadcast_to(lmod[:, :, None], (len(mids), 7, 7))
        mc = np.broadcast_to(lmod[:, None, :], (len(mids), 7, 7))
        msel = np.flatnonzero((mr < n_own).ravel())          # (m, j, k) flat, row owned
        mkey = mr.ravel()[msel] * N + rank_of[nodes[mc.ravel()[msel]]]
        del mr, mc
        ublk = np.unique(np.concatenate([skey, mkey]))
        blk_inv = np.searchsorted(ublk, skey)
        mblk = np.searchsorted(ublk, mkey)
        del mkey
    else:
        ublk, blk_inv = np.unique(skey, return_inverse=True)
    del skey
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
    mod_slot = mod_src = np.zeros(0, dtype=np.int64)
    if modules:
        m_i, jk = np.divmod(msel, 49)
        j, k = np.divmod(jk, 7)
        slots, srcs = [], []
        for u in range(2):
            row = gr[mblk, u]
            for v in range(2):
                ok = (row >= 0) & fc[mblk, v]
                b_ = mblk[ok]
                slots.append(indptr[row[ok] - rstart] + off[b_] + (fc[b_, 0] if v else 0))
                srcs.append(196 * m_i[ok] + 14 * (2 * j[ok] + u) + 2 * k[ok] + v)
        mod_slot = np.concatenate(slots)
        mod_src = np.concatenate(srcs)
        o = np.argsort(mod_slot, kind="stable")
        mod_slot = mod_slot[o].astype(it)
        mod_src = mod_src[o].astype(np.int32 if 196 * len(mids) < 2 ** 31 else np.int64)
        del slots, srcs, o, m_i, jk, j, k, msel, mblk
    return Partition(
        nodes=nodes, n_owned=n_own, spring_ids=sid, ends=ends,
        counted=own[a[sid]], n_capped=n_capped, gindex=gindex, vpos=vpos,
        rstart=rstart, n_rows=n_rows, n_free=n_free, ghosts=ghosts.astype(it),
        indptr=indptr.astype(it), indices=indices, n_blocks=nb,
        blk_inv=blk_inv.astype(small), blk_spring=spr.astype(small), blk_neg=(grp == 1) | (grp == 2),
        gmap=gmap, diag_slot=diag, mod_ids=mids, mod_nodes=lmod,
        mod_counted=own[network.centre[mids]], mod_slot=mod_slot, mod_src=mod_src)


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
    """One point of the distributed problem: X (local dofs), E (global), g (owned rows),
    l, dx, dy, c, blocks (3 s,) over the local springs; directions nx, ny on first use."""
    __slots__ = ("X", "E", "g", "l", "dx", "dy", "c", "blocks", "ident", "_n", "_psd",
                 "mblocks", "_mpsd")

    @property
    def nx(self):
        return self._dirs()[0]

    @property
    def ny(self):
        return self._dirs()[1]

    def _dirs(self):
        if not hasattr(self, "_n") or self._n is None:
            with np.errstate(divide="ignore", invalid="ignore"):
                self._n = (np.where(self.l > 0, self.dx / self.l, 0.0),
                           np.where(self.l > 0, self.dy / self.l, 0.0))
        return self._n


class DistributedSolver:
    """Newton workspace for one network on ``comm`` (module docstring): the PETSc backend
    of ``newton.minimise``."""

    def __init__(self, network: Network, comm=None, max_strain: float = MAX_STRAIN,
                 max_escapes: int = newton.MAX_ESCAPES):
        import itertools
        self.PETSc = require_petsc()
        self.comm = world() if comm is None else comm
        self.network = network
        self.max_strain = max_strain
        self.max_escapes = max_escapes
        self.saddle_escapes = 0
        self.far = far_node(network)
        from mpi4py import MPI
        self._MPI = MPI
        self._mats = {}
        self._mat_of = {}           # role -> state ident whose matrix it holds
        self._ids = itertools.count()
        self._term = self._term_counted = None   # the per-module term on the local modules
        self._build(modules=False)
        self._pc = None
        self._pc_key = None
        self._stale = False
        self._k = self._l0 = None
        # M = H - floor only: one MUMPS inertia per certificate, as few spring-sized arrays
        # as possible beside MUMPS's work space
        self.certificate = newton.Certificate(0.0, two_factors=False, gamma=0.0)
        self.pivot_checked = False          # a MUMPS inertia (``newton.Certificate``)
        self.cg_iterations = 0
        self.pc_setups = 0
        self.certificates = 0
        self.certificate_seconds = 0.0     # in positive_definite (the MUMPS inertia)

    def _build(self, modules: bool) -> None:
        """The partition (``modules``: with the per-module term's node pairs) and what
        depends on it: the ghosted vector, the work vectors, the near null space; matrices
        are made again on first use."""
        for role in list(self._mats):
            self.release(role)
        self._mat_of.clear()
        self.part = partition(self.network, internal_fixed_dofs(self.network, self.far),
                              self.comm.rank, self.comm.size, modules=modules)
        _release_free_memory()
        pt = self.part
        self._modules = modules
        if not self.comm.allreduce(len(pt.diag_slot) == pt.n_rows, op=self._MPI.LAND):
            raise InputError("a free node without springs: the reduced Hessian is singular")
        self._own = np.flatnonzero(pt.gindex[:2 * pt.n_owned] >= 0)
        self._vec = self.PETSc.Vec().createGhost(pt.ghosts, size=(pt.n_rows, pt.n_free),
                                                 comm=self.comm)
        self._xv = self.PETSc.Vec().createMPI((pt.n_rows, pt.n_free), comm=self.comm)
        self._yv = self._xv.duplicate()
        self._near_null = self._rigid_motions(lattice_positions(self.network, 1.0))
        # local dofs (m, 14) of the local modules' nodes, (node j, axis) as 2 j + axis
        self._mdofs = (2 * pt.mod_nodes[:, :, None] + np.arange(2)).reshape(-1, 14)

    def _set_constants(self, sc: physics.SpringConstants) -> None:
        """The local springs' constants and the per-module term on the local modules (the
        partition rebuilt with the module node pairs on the first solve that has one)."""
        if sc.has_module_term and not self._modules:
            self._build(modules=True)
        pt = self.part
        self._k, self._l0 = sc.k[pt.spring_ids], sc.l0[pt.spring_ids]
        self._term = self._term_counted = None
        if sc.has_module_term:
            self._term = local_module_term(sc, pt.mod_ids, pt.mod_nodes)
            c = pt.mod_counted
            self._term_counted = local_module_term(sc, pt.mod_ids[c], pt.mod_nodes[c])

    # -- vectors -----------------------------------------------------------------------
    def _local(self, v) -> np.ndarray:
        """v (owned rows) at every local dof (2 n,): owned and ghost values, 0 at held
        dofs."""
        gv = self._vec
        with gv.localForm() as lf:
            arr = lf.getArray()
            arr[:len(v)] = v
        gv.ghostUpdate(addv=self.PETSc.InsertMode.INSERT, mode=self.PETSc.ScatterMode.FORWARD)
        with gv.localForm() as lf:
            loc = lf.getArray(readonly=True)
            ext = np.empty(len(loc) + 1)
            ext[:-1] = loc
            ext[-1] = 0.0
        return ext[self.part.vpos]           # vpos -1 (held) reads the trailing 0

    def _mult(self, A, v) -> np.ndarray:
        self._xv.setArray(v)
        A.mult(self._xv, self._yv)
        return self._yv.getArray().copy()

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
    def evaluate(self, X) -> _State:
        k, l0 = self._k, self._l0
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
            c = physics.tension_over_length(k, l0, l)
            with np.errstate(divide="ignore", invalid="ignore"):
                w = np.where(l > 0, (k - c) / (l * l), 0.0)
        n, s = len(X), len(l)
        f = c * dx
        gl = np.bincount(e[0], f, n)
        gl -= np.bincount(e[2], f, n)
        np.multiply(c, dy, out=f)
        gl += np.bincount(e[1], f, n)
        gl -= np.bincount(e[3], f, n)
        mblocks = None
        if self._term is not None:       # the per-module term of the local modules
            xl = X.reshape(-1, 2)
            mp = physics.module_parts(xl, self._term)
            E += self.comm.allreduce(physics.module_parts(xl, self._term_counted,
                                                          hessian=False).E)
            gl += np.bincount(self._mdofs.ravel(), mp.grad.reshape(len(mp.grad), 14).ravel(),
                              n)
            mblocks = mp.blocks
        g = np.empty(pt.n_rows)
        g[pt.vpos[self._own]] = gl[self._own]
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
        st.mblocks, st._mpsd = mblocks, None
        st.ident = next(self._ids)
        return st

    def _module_psd(self, st: _State):
        """The per-module term's PSD-model blocks at st (None without a term)."""
        if self._term is None:
            return None
        if st._mpsd is None:
            st._mpsd = physics.module_parts(st.X.reshape(-1, 2), self._term, psd=True).blocks
        return st._mpsd

    def _psd_blocks(self, st: _State) -> np.ndarray:
        k = self._k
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

    def matrix(self, blocks, role: str = "H", mblocks=None):
        """The reduced Hessian (distributed AIJ) from local spring blocks (3 s,) and the
        local modules' blocks ``mblocks`` (m, 14, 14) of a per-module term, in the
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
            if mblocks is not None:
                i0, i1 = np.searchsorted(pt.mod_slot, [p0, p1])
                v += np.bincount(pt.mod_slot[i0:i1] - p0,
                                 mblocks.reshape(-1)[pt.mod_src[i0:i1]], p1 - p0)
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

    def amg(self, st: _State, shift: float):
        """One GAMG V-cycle of the PSD model at st shifted by ``shift`` I (a
        preconditioner)."""
        PETSc = self.PETSc
        # the Hessian's matrix is freed during the setup, whose temporaries are the solve's
        # peak memory (refilled on its next use)
        self.release("H")
        self._mat_of.pop("H", None)
        A = self.matrix(self._psd_blocks(st), role="P", mblocks=self._module_psd(st))
        A.shift(shift)
        A.setNearNullSpace(PETSc.NullSpace().create(vectors=self._near_null, comm=self.comm))
        pc = PETSc.PC().create(comm=self.comm)
        pc.setOperators(A)
        pc.setOptionsPrefix(AMG_PREFIX)
        pc.setType("gamg")
        pc.setFromOptions()
        pc.setUp()
        _release_free_memory()           # the setup's temporaries (~ the hierarchy's size)
        self.pc_setups += 1
        return pc

    def _hessian(self, st: _State):
        """The Hessian at st (the workspace's "H" matrix, refilled only for a new state)."""
        if self._mat_of.get("H") != st.ident or "H" not in self._mats:
            self.matrix(st.blocks, role="H", mblocks=st.mblocks)
            self._mat_of["H"] = st.ident
        return self._mats["H"]

    # -- the backend operations (``newton.Backend``) -------------------------------------
    def minimise(self, x0, sc: physics.SpringConstants, gtol: float, max_iterations: int):
        """``newton.minimise`` from x0 (N, 2, internal gauge) at the spring constants sc.
        Returns (x (N, 2) on every rank, E, iterations, None, energy history)."""
        self._set_constants(sc)
        pt = self.part
        self._mat_of.clear()
        X0 = np.ascontiguousarray(x0[pt.nodes], dtype=float).reshape(-1)
        try:
            m = newton.minimise(self, X0, gtol, max_iterations, self.certificate,
                                self.max_escapes, per_spring=not sc.has_module_term)
        finally:
            self._drop_pc()
            self.release("P")
        self.saddle_escapes += m.escapes
        return self._gather(m.state.X), m.state.E, m.iterations, None, m.history

    def state_at(self, x, sc: physics.SpringConstants) -> _State:
        """The state at x (N, 2, internal gauge) for spring constants sc (collective)."""
        self._set_constants(sc)
        pt = self.part
        return self.evaluate(np.ascontiguousarray(x[pt.nodes], dtype=float).reshape(-1))

    def to_internal(self, x):
        """x rotated about the anchor so that the chord anchor -> far node lies along +x."""
        return to_internal(x, self.network, self.far)

    def moved(self, st: _State, p):
        return st.X + self._local(p)

    def dot(self, a, b) -> float:
        return self.comm.allreduce(float(a @ b))

    def max_abs(self, v) -> float:
        return self.comm.allreduce(float(np.abs(v).max()) if len(v) else 0.0,
                                   op=self._MPI.MAX)

    def all_min(self, v: float) -> float:
        return self.comm.allreduce(v, op=self._MPI.MIN)

    def all_max(self, v: float) -> float:
        return self.comm.allreduce(v, op=self._MPI.MAX)

    def all_true(self, v: bool) -> bool:
        return bool(self.comm.allreduce(bool(v), op=self._MPI.LAND))

    def hess_matvec(self, st: _State, v):
        return self._mult(self._hessian(st), v)

    def model_matvec(self, st: _State, v):
        """C(st) v over the owned rows, spring by spring (no matrix: C's blocks differ from
        H's only on compressed springs, and a second matrix would cost its memory)."""
        if getattr(st, "_psd", None) is None:
            st._psd = self._psd_blocks(st)
        b, e, n = st._psd, self.part.ends, len(st.l)
        vl = self._local(v)
        ax = vl[e[0]] - vl[e[2]]
        ay = vl[e[1]] - vl[e[3]]
        fx = b[:n] * ax + b[n:2 * n] * ay
        fy = b[n:2 * n] * ax + b[2 * n:] * ay
        m = len(vl)
        ol = np.bincount(e[0], fx, m) - np.bincount(e[2], fx, m)
        ol += np.bincount(e[1], fy, m) - np.bincount(e[3], fy, m)
        mb = self._module_psd(st)
        if mb is not None:
            vm = vl[self._mdofs]                                  # (m, 14)
            ol += np.bincount(self._mdofs.ravel(), np.einsum("mab,mb->ma", mb, vm).ravel(), m)
        out = np.empty(self.part.n_rows)
        out[self.part.vpos[self._own]] = ol[self._own]
        return out

    def diag_scale(self, st: _State) -> float:
        d = self._hessian(st).getDiagonal()
        try:
            return d.norm(self.PETSc.NormType.NORM_1) / max(self.part.n_free, 1)
        finally:
            d.destroy()

    def max_diag(self, st: _State) -> float:
        d = self._hessian(st).getDiagonal()
        try:
            return d.norm(self.PETSc.NormType.NORM_INFINITY)
        finally:
            d.destroy()

    def _drop_pc(self) -> None:
        if self._pc is not None:
            self._pc.destroy()
        self._pc = self._pc_key = None

    def preconditioner(self, st: _State, kind: str, mu: float, fresh: bool):
        """One V-cycle of the PSD model shifted by (mu + 1e-8) s (mu of a PSD-model step,
        0 for a Newton step), kept until a CG gets long (PC_REBUILD_CG) or on request
        (``fresh``); None when a fresh one is asked for and the kept one is of this very
        matrix."""
        m = mu if kind == "C" else 0.0
        key = (st.ident, m)
        if fresh and self._pc_key == key:
            return None
        if self._pc is None or self._stale or fresh:
            self._drop_pc()
            self._stale = False
            s = self.diag_scale(st) or 1.0
            self._pc = self.amg(st, (m + 1e-8) * s)
            self._pc_key = key
        pc, xv, yv = self._pc, self._xv, self._yv

        def apply(r):
            xv.setArray(r)
            pc.apply(xv, yv)
            return yv.getArray().copy()
        return apply

    def note_cg(self, iterations: int) -> None:
        self.cg_iterations += iterations
        if iterations >= PC_REBUILD_CG:
            self._stale = True

    def spring_change(self, p):
        return self._change(self._local(p))

    def capped_lengths(self, st: _State):
        return st.l[:self.part.n_capped]

    def spring_k(self):
        return self._k

    def positive_definite(self, blocks, keep: bool) -> bool:
        """No negative and no null pivot in a parallel MUMPS LDL^T of the matrix of
        ``blocks`` (factor discarded; the V-cycle's memory freed first)."""
        self._drop_pc()
        self.release("P")
        self._mat_of.pop("H", None)
        return self._inertia_ok(self.matrix(blocks, role="H"))

    def hessian_positive_definite(self, st: _State, keep: bool) -> bool:
        self._drop_pc()
        self.release("P")
        return self._inertia_ok(self._hessian(st))

    def _inertia_ok(self, H) -> bool:
        self.certificates += 1
        t0 = time.perf_counter()
        neg, zero, _ = mat_inertia(H, CERT_PREFIX)
        self.certificate_seconds += time.perf_counter() - t0
        return neg == 0 and zero == 0

    def negative_curvature(self, st: _State):
        """``newton.lobpcg`` preconditioned by the V-cycle of the PSD model (which exceeds H
        by the compressed springs' transverse terms), from a seeded start per rank."""
        M = self.preconditioner(st, "H", 0.0, fresh=True) or self.preconditioner(
            st, "H", 0.0, fresh=False)
        return newton.lobpcg(self, st, M, seed=[0, self.comm.rank])

    # -- the trust region in spring strain ----------------------------------------------
    def _change(self, vl) -> np.ndarray:
        """Change (2, c) (x; y) of the local capped springs' vectors for local dof values vl."""
        e, c = self.part.ends, self.part.n_capped
        out = np.empty((2, c))
        for i in range(2):
            np.take(vl, e[i, :c], out=out[i])
            out[i] -= vl[e[i + 2, :c]]
        return out

    def _gather(self, X) -> np.ndarray:
        """The owned nodes' positions from every rank: x (N, 2) on every rank."""
        pt = self.part
        own = pt.nodes[:pt.n_owned]
        parts = self.comm.allgather((own, X[:2 * pt.n_owned].reshape(-1, 2)))
        x = np.empty((self.network.n_nodes, 2))
        for ids, pos in parts:
            x[ids] = pos
        return x


def check_supported(params: Params) -> None:
    """InputError unless the distributed solver has every term ``params`` switches on (it
    has all of them)."""


def local_module_term(sc: physics.SpringConstants, ids, nodes) -> physics.SpringConstants:
    """Spring constants carrying only the per-module term of modules ``ids``, on local node
    numbers ``nodes`` (m, 7) (for ``physics.module_parts`` on local positions)."""
    if sc.pneumatic is not None:
        t = dataclasses.replace(sc.pneumatic, nodes=nodes, n=sc.pneumatic.n[ids])
        return physics.SpringConstants(k=sc.k[:0], l0=sc.l0[:0], pneumatic=t)
    g = sc.gas
    return physics.SpringConstants(k=sc.k[:0], l0=sc.l0[:0], gas=physics.GasTerm(
        nodes=nodes[:, :6], c=g.c[ids], A_ref=g.A_ref[ids]))
