"""Spring energy, its gradient and Hessian, and the TRF residuals: pure functions of
(positions, network, spring constants). E = sum_e 1/2 k_e (l_e - l0_e)^2 [N mm], plus a
per-module term over each module's 7 nodes (perimeter 0..5, centre) where the parameters
have one: the pneumatic module's air and core (``PneumaticTerm``, ``[module] model =
"pneumatic"``) or the spring model's optional sealed air (``GasTerm``, ``[gas] fraction``)."""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

try:  # the mat-vec kernels without scipy's per-call dispatch (~10 us at 209 modules)
    from scipy.sparse._sparsetools import csc_matvec as _csc_matvec
    from scipy.sparse._sparsetools import csr_matvec as _csr_matvec
except ImportError:  # pragma: no cover - other scipy layouts
    _csr_matvec = _csc_matvec = None

from .errors import InputError
from .network import LINK, MEMBRANE, SLEEVE, Network
from .params import Params, air_amount, free_radius, k_internal_of_level, radius_of_level


@dataclass(frozen=True)
class GasTerm:
    """Air sealed in each module, isothermal, on the shoelace area A_i of its 6 perimeter
    nodes, with its pressure at the free state carried by the springs' rest state:

        E_i = c_i (a - 1 - ln a),  a = A_i / A_ref_i,  c_i = fraction p depth A_ref_i [N mm]

    (-c ln A is the isothermal gas, p V = const; the linear term is the free-state pressure
    the springs already balance). dE/dA = c (1 / A_ref - 1 / A) vanishes at A_ref, the area
    of the free module (the regular hexagon of circumradius r*(s)), so a free module keeps
    its radius; d2E/dA2 = c / A^2 is the air's stiffness against a change of area (p depth /
    A_ref per unit area at the free state). One 12 x 12 Hessian block per module.

    nodes : (M, 6) perimeter nodes (CCW); c : (M,) [N mm]; A_ref : (M,) [mm^2]."""
    nodes: np.ndarray
    c: np.ndarray
    A_ref: np.ndarray


@dataclass(frozen=True)
class PneumaticTerm:
    """The interior of every module of the pneumatic model: air sealed in its membrane and
    the rigid core inside it. Per module, over its 7 nodes (perimeter P_0..P_5 CCW, centre C):

        E_air  = n (a - 1 - ln a),  a = A / A_atm,  A_atm = n / (p_atm depth)
        E_core = sum_j 1/2 k_core max(r_core - |P_j - C|, 0)^2
        E_tie  = 1/2 k_core |C - mean_j P_j|^2
        E_bend = sum_j 1/2 k_bend (theta_j - 2 pi / 3)^2                         [N mm]

    E_air is -n ln V + p_atm V (isothermal, V = A depth) up to a constant: n = n R T [N mm],
    A the shoelace area [mm^2], A_atm the area at which the air would be at ambient
    pressure; dE/dA = -(p - p_atm) depth. The core is a rigid disc of radius r_core at C
    that the membrane nodes cannot enter (a penalty contact: no force until touched); the
    core is bonded to the membrane's rims, so C follows the perimeter's centroid (E_tie,
    which vanishes on a free module and carries no inflation). E_bend is the membrane
    wall's bending stiffness at each node's interior angle theta_j (zero on the regular
    hexagon): without it a module whose membrane is slack (p = p_atm) would have no
    stiffness against shearing its hexagon.

    nodes : (M, 7) perimeter nodes then the centre; n : (M,) [N mm]; ambient : p_atm depth
    [N/mm]; depth [mm]; core_radius [mm]; k_core [N/mm]; k_bend [N mm/rad]."""
    nodes: np.ndarray
    n: np.ndarray
    ambient: float
    depth: float
    core_radius: float
    k_core: float
    k_bend: float = 0.0

    @property
    def gas(self) -> GasTerm:
        """E_air as a ``GasTerm`` (the same energy: c = n, A_ref = A_atm)."""
        return GasTerm(nodes=self.nodes[:, :6], c=self.n, A_ref=self.n / self.ambient)


@dataclass(frozen=True)
class SpringConstants:
    """k : (S,) stiffness [N/mm]; l0 : (S,) rest length [mm]; gas : the spring model's
    optional sealed air; pneumatic : the pneumatic model's interiors (None: off; never both)."""
    k: np.ndarray
    l0: np.ndarray
    gas: GasTerm | None = None
    pneumatic: PneumaticTerm | None = None

    @property
    def has_module_term(self) -> bool:
        """A per-module term (7-node Hessian blocks, ``module_parts``) is on."""
        return self.gas is not None or self.pneumatic is not None


def spring_constants(network: Network, levels, params: Params,
                     boundary_active: bool = False) -> SpringConstants:
    """Stiffness and rest length of every spring at module levels ``levels`` (M,)."""
    mp = params.module
    s = np.asarray(levels, dtype=float)
    kind = network.kind
    k = np.zeros(network.n_springs)
    l0 = network.rest_fixed.copy()
    if mp.pneumatic:          # no internal springs: the air and the core (PneumaticTerm)
        l0[network.internal] = mp.core_radius
    else:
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
    gas = pn = None
    if params.gas.fraction > 0:
        a_ref = 1.5 * np.sqrt(3.0) * free_radius(s, mp) ** 2       # regular hexagon
        gp = params.gas
        gas = GasTerm(nodes=network.perimeter, c=gp.fraction * gp.pressure * gp.depth * a_ref,
                      A_ref=a_ref)
    if mp.pneumatic:
        n = air_amount(s, mp) * np.ones(network.n_modules)
        if not (n > 0).all():
            raise InputError(f"[module] membrane_rest_length = {mp.membrane_rest_length}: "
                             "the air amount of a free module is not positive; expected a "
                             "rest length below the deflated radius r_min")
        pn = PneumaticTerm(nodes=module_nodes(network), n=n,
                           ambient=mp.ambient_pressure * mp.depth, depth=mp.depth,
                           core_radius=mp.core_radius, k_core=mp.k_core, k_bend=mp.k_bend)
    return SpringConstants(k=k, l0=l0, gas=gas, pneumatic=pn)


def module_nodes(network: Network) -> np.ndarray:
    """(M, 7) each module's perimeter nodes 0..5, then its centre: the node order of the
    per-module Hessian blocks."""
    return np.concatenate([network.perimeter, network.centre[:, None]], axis=1)


def gas_areas(x: np.ndarray, gas: GasTerm) -> np.ndarray:
    """Shoelace area of every module's perimeter polygon (M,) [mm^2]."""
    return _gas_parts(x, gas)[3]


def _gas_parts(x: np.ndarray, gas: GasTerm):
    """(E, dE/dA (M,), dA/dx (M, 6, 2), A (M,)); E = inf if a polygon is not positive."""
    P = x[gas.nodes]
    Pn, Pp = P[:, _NEXT], P[:, _PREV]
    A = 0.5 * (P[..., 0] * Pn[..., 1] - Pn[..., 0] * P[..., 1]).sum(axis=1)
    dA = 0.5 * np.stack([Pn[..., 1] - Pp[..., 1], Pp[..., 0] - Pn[..., 0]], axis=-1)
    if (A <= 0).any():
        return math.inf, np.full(len(A), np.nan), dA, A
    a = A / gas.A_ref
    E = float(np.dot(gas.c, a - 1.0 - np.log(a)))
    return E, gas.c * (1.0 / gas.A_ref - 1.0 / A), dA, A


def gas_energy(x: np.ndarray, gas: GasTerm) -> float:
    return _gas_parts(x, gas)[0]


def gas_gradient(x: np.ndarray, gas: GasTerm, n_nodes: int, parts=None) -> np.ndarray:
    """dE_gas/dx (N, 2) [N]; ``parts``: ``_gas_parts(x, gas)`` if already at hand."""
    _, dEdA, dA, _ = _gas_parts(x, gas) if parts is None else parts
    g = np.zeros((n_nodes, 2))
    f = dEdA[:, None, None] * dA
    for c in range(2):
        g[:, c] = np.bincount(gas.nodes.ravel(), f[..., c].ravel(), minlength=n_nodes)
    return g


# d2A/dx2 of a hexagon over (node j, axis) flattened as 2 j + axis: A = 1/2 sum_j (x_j y_j+1 -
# x_j+1 y_j), so d2A / dx_j dy_j+1 = 1/2 and d2A / dx_j dy_j-1 = -1/2 (and the transposes).
_NEXT = (np.arange(6) + 1) % 6
_PREV = (np.arange(6) - 1) % 6
_AREA_HESS = np.zeros((12, 12))
for _j in range(6):
    _AREA_HESS[2 * _j, 2 * _NEXT[_j] + 1] += 0.5
    _AREA_HESS[2 * _j, 2 * _PREV[_j] + 1] -= 0.5
_AREA_HESS = _AREA_HESS + _AREA_HESS.T


def gas_hessian_blocks(x: np.ndarray, gas: GasTerm, psd: bool = False,
                       parts=None) -> np.ndarray:
    """(M, 12, 12) d2E_gas/dx2 per module over its perimeter nodes (node j, axis):
    c / A^2 dA dA^T + dE/dA d2A/dx2. ``psd=True`` keeps the first (positive semidefinite)
    term only, as the solvers' PSD model does with compressed springs. ``parts``: as in
    ``gas_gradient``."""
    _, dEdA, dA, A = _gas_parts(x, gas) if parts is None else parts
    v = dA.reshape(len(A), 12)
    H = (gas.c / A ** 2)[:, None, None] * v[:, :, None] * v[:, None, :]
    if not psd:
        H = H + dEdA[:, None, None] * _AREA_HESS[None]
    return H


@dataclass(frozen=True)
class ModuleParts:
    """The per-module term at one x: E [N mm]; grad (M, 7, 2) its dE/dx at each module's
    nodes (``module_nodes`` order) [N]; blocks (M, 14, 14) its Hessian over (node j, axis)
    flattened as 2 j + axis [N/mm], None when not asked for."""
    E: float
    grad: np.ndarray
    blocks: np.ndarray | None


# E_tie's Hessian: k_core w w^T (x) I_2 with w = (-1/6 x 6, 1) over (P_0..P_5, C).
_TIE_W = np.r_[np.full(6, -1.0 / 6.0), 1.0]
_TIE_HESS = np.kron(np.outer(_TIE_W, _TIE_W), np.eye(2))


def module_parts(x: np.ndarray, sc: SpringConstants, hessian: bool = True,
                 psd: bool = False) -> ModuleParts | None:
    """The per-module term of ``sc`` at x (N, 2) (None when it has none). ``psd``: the
    PSD model's blocks (the air's pressure term d2A dropped, a compressed core contact's
    transverse term clamped at 0, as for the springs)."""
    if sc.gas is not None:
        return _module_parts_gas(x, sc.gas, hessian, psd)
    if sc.pneumatic is not None:
        return pneumatic_parts(x, sc.pneumatic, hessian, psd)
    return None


def _module_parts_gas(x, gas: GasTerm, hessian: bool, psd: bool) -> ModuleParts:
    parts = _gas_parts(x, gas)
    E, dEdA, dA, A = parts
    grad = np.zeros((len(A), 7, 2))
    grad[:, :6] = dEdA[:, None, None] * dA
    blocks = None
    if hessian:
        blocks = np.zeros((len(A), 14, 14))
        blocks[:, :12, :12] = gas_hessian_blocks(x, gas, psd, parts)
    return ModuleParts(E, grad, blocks)


def pneumatic_parts(x: np.ndarray, t: PneumaticTerm, hessian: bool = True,
                    psd: bool = False) -> ModuleParts:
    """``PneumaticTerm``'s E, gradient and Hessian blocks (``ModuleParts``)."""
    air = _module_parts_gas(x, t.gas, hessian, psd)
    E, grad = air.E, air.grad
    blocks = air.blocks
    P = x[t.nodes[:, :6]]                                   # (M, 6, 2)
    C = x[t.nodes[:, 6]]                                    # (M, 2)
    d = P - C[:, None, :]
    l = np.sqrt((d * d).sum(axis=-1))                       # (M, 6)
    k, r = t.k_core, t.core_radius
    pen = np.maximum(r - l, 0.0)                            # core penetration [mm]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(l[..., None] > 0, d / l[..., None], 0.0)
    fc = (-k * pen)[..., None] * u                          # dE_core/dP_j
    tie = C - P.mean(axis=1)                                # (M, 2)
    E = E + 0.5 * k * float((pen * pen).sum()) + 0.5 * k * float((tie * tie).sum())
    grad = grad.copy()
    grad[:, :6] += fc - (k / 6.0) * tie[:, None, :]
    grad[:, 6] += -fc.sum(axis=1) + k * tie
    if hessian:
        act = pen > 0
        cj = np.where(act, k * (1.0 - r / np.where(l > 0, l, r)), 0.0)   # f / l, < 0
        if psd:
            cj = np.maximum(cj, 0.0)
        blocks = blocks + k * _TIE_HESS
        if act.any():                 # the core's contact springs P_j - C, where touched
            uu = u[..., :, None] * u[..., None, :]          # (M, 6, 2, 2)
            K = (np.where(act, k, 0.0)[..., None, None] - cj[..., None, None]) * uu \
                + cj[..., None, None] * np.eye(2)
            blocks = blocks + (K.reshape(len(K), 24) @ _CORE_MAP).reshape(-1, 14, 14)
    if t.k_bend > 0:
        Eb, gb, Hb = _bend_parts(P, t.k_bend, hessian, psd)
        E += Eb
        grad[:, :6] += gb
        if hessian:
            blocks[:, :12, :12] += Hb
    return ModuleParts(E, grad, blocks)


def _core_map() -> np.ndarray:
    """(24, 196): the 2 x 2 blocks K_j (6 x 4) of the springs P_j - C to the module's
    14 x 14 block: +K_j on (j, j) and (C, C), -K_j on (j, C) and (C, j)."""
    T = np.zeros((6, 2, 2, 7, 2, 7, 2))
    for j in range(6):
        for u in range(2):
            for v in range(2):
                T[j, u, v, j, u, j, v] += 1
                T[j, u, v, 6, u, 6, v] += 1
                T[j, u, v, j, u, 6, v] -= 1
                T[j, u, v, 6, u, j, v] -= 1
    return T.reshape(24, 196)


def _bend_maps():
    """theta_j's gradient over (P_0..P_5) from (ga, gb) of vertex j: (6, 4, 12), (ga, gb -
    ga, -gb) on nodes (j-1, j, j+1); and its second-order term from (wa, wb) 2 x 2 blocks of
    vertex j: (48, 144), +wa on (j-1, j-1), (j, j), -wa on (j-1, j), (j, j-1); -wb on (j+1,
    j+1), (j, j), +wb on (j+1, j), (j, j+1)."""
    TD = np.zeros((6, 2, 2, 6, 2))          # (j, which: ga | gb, comp, node, axis)
    TH = np.zeros((6, 2, 2, 2, 6, 2, 6, 2))  # (j, which, u, v, node, u, node, v)
    for j in range(6):
        p, n = _PREV[j], _NEXT[j]
        for c in range(2):
            TD[j, 0, c, p, c] += 1
            TD[j, 0, c, j, c] -= 1
            TD[j, 1, c, j, c] += 1
            TD[j, 1, c, n, c] -= 1
        for u in range(2):
            for v in range(2):
                for (i, q, sg) in ((p, p, 1), (j, j, 1), (p, j, -1), (j, p, -1)):
                    TH[j, 0, u, v, i, u, q, v] += sg
                for (i, q, sg) in ((n, n, -1), (j, j, -1), (n, j, 1), (j, n, 1)):
                    TH[j, 1, u, v, i, u, q, v] += sg
    return TD.reshape(6, 4, 12), TH.reshape(48, 144)


_CORE_MAP = _core_map()
_BEND_D, _BEND_H = _bend_maps()


def _phi_derivatives(a):
    """Gradient (..., 2) and Hessian (..., 2, 2) of phi(a) = atan2(a_y, a_x):
    grad = (-a_y, a_x) / r^2; d2/dx2 = 2 x y / r^4, d2/dxdy = (y^2 - x^2) / r^4,
    d2/dy2 = -2 x y / r^4."""
    x, y = a[..., 0], a[..., 1]
    r2 = x * x + y * y
    g = np.stack([-y, x], axis=-1) / r2[..., None]
    r4 = r2 * r2
    h = np.empty(a.shape + (2,))
    h[..., 0, 0] = 2 * x * y / r4
    h[..., 0, 1] = h[..., 1, 0] = (y * y - x * x) / r4
    h[..., 1, 1] = -2 * x * y / r4
    return g, h


def _bend_parts(P, k_bend: float, hessian: bool, psd: bool):
    """E_bend (``PneumaticTerm``), its gradient (M, 6, 2) and Hessian blocks (M, 12, 12).
    theta_j = phi(a) - phi(b), a = P_j-1 - P_j, b = P_j+1 - P_j (CCW: 2 pi / 3 on the
    regular hexagon). ``psd``: k_bend grad theta grad theta^T only (Gauss-Newton)."""
    a = P[:, _PREV] - P
    b = P[:, _NEXT] - P
    th = np.mod(np.arctan2(a[..., 1], a[..., 0]) - np.arctan2(b[..., 1], b[..., 0]),
                2 * np.pi)
    dev = th - 2 * np.pi / 3
    E = 0.5 * k_bend * float((dev * dev).sum())
    ga, ha = _phi_derivatives(a)
    gb, hb = _phi_derivatives(b)
    M = len(P)
    G = np.concatenate([ga, gb], axis=-1).transpose(1, 0, 2)              # (6, M, 4)
    D = np.matmul(G, _BEND_D).transpose(1, 0, 2)                           # (M, 6, 12)
    grad = (k_bend * np.matmul(dev[:, None, :], D)[:, 0]).reshape(M, 6, 2)
    if not hessian:
        return E, grad, None
    H = k_bend * np.matmul(D.transpose(0, 2, 1), D)
    if not psd:
        w = (k_bend * dev)[..., None, None, None] * np.stack([ha, hb], axis=2)  # (M,6,2,2,2)
        H = H + (w.reshape(M, 48) @ _BEND_H).reshape(M, 12, 12)
    return E, grad, H


def pneumatic_state(x: np.ndarray, t: PneumaticTerm):
    """Per module: gauge pressure p - p_atm [MPa] (M,), area A [mm^2] (M,) and the core's
    contact force on each perimeter node (M, 6) [N] (>= 0, pushing outwards)."""
    A = gas_areas(x, t.gas)
    p = t.n / (A * t.depth) - t.ambient / t.depth
    d = x[t.nodes[:, :6]] - x[t.nodes[:, 6]][:, None, :]
    l = np.sqrt((d * d).sum(axis=-1))
    return p, A, t.k_core * np.maximum(t.core_radius - l, 0.0)


def _add_module_gradient(g: np.ndarray, parts: ModuleParts, sc: SpringConstants) -> None:
    """g (N, 2) += the per-module term's gradient (a GasTerm's has no centre entries)."""
    if sc.pneumatic is not None:
        nodes, grad = sc.pneumatic.nodes, parts.grad
    else:
        nodes, grad = sc.gas.nodes, parts.grad[:, :6]
    for c in range(2):
        g[:, c] += np.bincount(nodes.ravel(), grad[..., c].ravel(), minlength=len(g))


def spring_geometry(x: np.ndarray, network: Network):
    """d : (S, 2) vector a -> b [mm]; l : (S,) length [mm]."""
    d = x[network.springs[:, 1]] - x[network.springs[:, 0]]
    return d, np.sqrt(np.einsum("ij,ij->i", d, d))


def energy(x: np.ndarray, network: Network, sc: SpringConstants) -> float:
    _, l = spring_geometry(x, network)
    E = float(0.5 * np.dot(sc.k, (l - sc.l0) ** 2))
    mp = module_parts(x, sc, hessian=False)
    return E if mp is None else E + mp.E


def tension_over_length(k, l0, l):
    """c = k (1 - l0/l) = f / l [N/mm]; exact k for zero-length springs."""
    with np.errstate(divide="ignore", invalid="ignore"):
        c = k * (1.0 - np.where(l0 > 0, l0 / l, 0.0))
    return c


def gradient(x: np.ndarray, network: Network, sc: SpringConstants) -> np.ndarray:
    """dE/dx, (N, 2) [N]: spring e pulls a towards b with f = k (l - l0)."""
    d, l = spring_geometry(x, network)
    fd = tension_over_length(sc.k, sc.l0, l)[:, None] * d
    n = network.n_nodes
    a, b = network.springs[:, 0], network.springs[:, 1]
    g = np.empty((n, 2))
    for c in range(2):
        g[:, c] = np.bincount(b, fd[:, c], minlength=n) - np.bincount(a, fd[:, c], minlength=n)
    mp = module_parts(x, sc, hessian=False)
    if mp is not None:
        _add_module_gradient(g, mp, sc)
    return g


def spring_hessian_blocks(x, network: Network, sc: SpringConstants, psd: bool = False):
    """(S, 2, 2) block K_e with H_bb = H_aa = K_e, H_ab = -K_e.

    K_e = k n n^T + c (I - n n^T), c = k (1 - l0/l). A compressed spring (c < 0) makes K_e
    indefinite; ``psd=True`` clamps c at 0 (a Gauss-Newton-like model, always PSD)."""
    d, l = spring_geometry(x, network)
    c = tension_over_length(sc.k, sc.l0, l)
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
    template : an F x F CSC matrix with this structure (its ``data`` a read-only zero-stride
        view); assembled Hessians are shallow copies of it with their own ``data`` (no
        per-call format checks)
    module_scatter : (nnz, 196 M) sparse map from the per-module term's 14 x 14 blocks
        (``module_parts``, flattened) to the matrix data; None if the pattern was built
        without it (then the pairs of a module's nodes not joined by a spring are not in it)
    """
    free: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray
    scatter: sp.csc_matrix
    incidence: sp.csr_matrix
    ends: np.ndarray
    template: sp.csc_matrix
    module_scatter: sp.csc_matrix | None = None

    @property
    def size(self) -> int:
        return len(self.free)


def free_dofs(network: Network) -> np.ndarray:
    """Unknown dofs: all but the anchor node and the y of the anchor-edge node (gauge)."""
    fixed = np.zeros(2 * network.n_nodes, dtype=bool)
    a, s = network.anchor, network.anchor_edge_node
    fixed[[2 * a, 2 * a + 1, 2 * s + 1]] = True
    return np.flatnonzero(~fixed)


def hessian_pattern(network: Network, free: np.ndarray | None = None,
                    modules: bool = False) -> HessianPattern:
    """The reduced Hessian's structure; ``modules``: with every pair of each module's 7
    nodes (the per-module term's 14 x 14 blocks) and ``module_scatter``.

    Built at the level of 2 x 2 node blocks, never of all dof entries at once, in int32
    where the sizes allow: its peak memory stays near what it returns (at 1e5 modules
    ~0.5 GB kept; the entry-level construction peaked at 2.0 GB)."""
    free = free_dofs(network) if free is None else free
    n = network.n_nodes
    S = network.n_springs
    a, b = network.springs[:, 0], network.springs[:, 1]
    # Node blocks (aa, ab, ba, bb) per spring, then (gas) all 36 (P_j, P_k) of each module.
    key = np.stack([a * n + a, a * n + b, b * n + a, b * n + b], axis=1).reshape(-1)
    if modules:
        per = module_nodes(network).astype(np.int64)
        key = np.concatenate([key, (per[:, :, None] * n + per[:, None, :]).reshape(-1)])
    ukey, binv = np.unique(key, return_inverse=True)          # sorted by (row, col)
    del key
    binv = binv.reshape(-1).astype(np.int32)
    brow = (ukey // n).astype(np.int32)
    bcol = (ukey % n).astype(np.int32)
    del ukey
    red = np.full(2 * n, -1, dtype=np.int32)                   # full dof -> unknown, or -1
    red[free] = np.arange(len(free), dtype=np.int32)
    kept = (red >= 0).astype(np.int32)
    # Reduced dof row 2i+u holds, for each block (i, j) in column order, its kept columns
    # (2j, 2j+1): the block's first entry sits after the kept columns of the row's earlier
    # blocks, and every kept row of node i has the same length.
    w = kept[2 * bcol] + kept[2 * bcol + 1]
    row_len = np.bincount(brow, weights=w, minlength=n).astype(np.int64)
    before = np.cumsum(w) - w                                   # kept columns before, in all rows
    first = np.searchsorted(brow, brow)                         # first block of its node row
    before -= before[first]
    lens = np.repeat(row_len, 2)[free]                          # per unknown row
    indptr = np.concatenate([[0], np.cumsum(lens)])
    nnz_h = int(indptr[-1])
    indices = np.empty(nnz_h, dtype=np.int32)
    slot = {}            # (u, v) -> (blocks,) data slot of entry (2i+u, 2j+v), or -1
    for u in (0, 1):
        r = red[2 * brow + u]
        base = np.where(r >= 0, indptr[np.maximum(r, 0)], -1)
        for v in (0, 1):
            c = red[2 * bcol + v]
            s = base + before + (kept[2 * bcol] if v else 0)
            s = np.where((r >= 0) & (c >= 0), s, -1).astype(np.int32)
            indices[s[s >= 0]] = c[s >= 0]
            slot[u, v] = s
    del base, before, r, c
    # Per spring (block q = aa, ab, ba, bb) the data slots of its Kxx, Kxy, Kyy entries.
    # Built column by column (column c S + e: component c of spring e), so that no sort of
    # the 16 S entries is needed: CSC straight from the arrays.
    bq = binv[:4 * S].reshape(S, 4)
    sign = np.array([1, -1, -1, 1], dtype=np.int8)
    cols = [slot[0, 0][bq],
            np.stack([slot[0, 1][bq], slot[1, 0][bq]], axis=2).reshape(S, 8),
            slot[1, 1][bq]]
    signs = [np.broadcast_to(sign, (S, 4)), np.broadcast_to(np.repeat(sign, 2), (S, 8)),
             np.broadcast_to(sign, (S, 4))]
    counts = np.concatenate([(q >= 0).sum(axis=1) for q in cols])        # per column
    rows = np.concatenate([q[q >= 0] for q in cols])
    vals = np.concatenate([g[q >= 0] for q, g in zip(cols, signs)]).astype(float)
    del cols
    cptr = np.concatenate([[0], np.cumsum(counts)])
    scatter = sp.csc_matrix((vals, rows, cptr), shape=(nnz_h, 3 * S))
    del rows, vals
    # dE/dx: node b gets +f n, node a gets -f n, per axis.
    fr = np.concatenate([2 * b, 2 * b + 1, 2 * a, 2 * a + 1])
    fc = np.concatenate([np.arange(S), S + np.arange(S), np.arange(S), S + np.arange(S)])
    fv = np.concatenate([np.ones(2 * S), -np.ones(2 * S)])
    incidence = sp.csr_matrix((fv, (fr, fc)), shape=(2 * n, 2 * S))
    del fr, fc, fv
    ends = np.ascontiguousarray(np.stack([2 * b, 2 * b + 1, 2 * a, 2 * a + 1]))
    f = len(free)
    indptr = indptr.astype(np.int32)
    # its data is never read (assemble_blocks gives each copy its own): a zero-stride view
    # instead of nnz zeros (0.9 kB per module)
    template = sp.csc_matrix((np.broadcast_to(np.zeros(1), (nnz_h,)), indices, indptr),
                             shape=(f, f))
    module_scatter = None
    if modules:
        # module m, block (j, k), entry (u, v) -> column 196 m + 14 (2 j + u) + 2 k + v
        M = len(network.perimeter)
        gb = binv[4 * S:]
        gslot = np.stack([np.stack([slot[u, v][gb] for v in (0, 1)], axis=-1)
                          for u in (0, 1)], axis=-2).reshape(M, 7, 7, 2, 2)  # (m, j, k, u, v)
        col = np.arange(196 * M).reshape(M, 7, 2, 7, 2).transpose(0, 1, 3, 2, 4)
        ok = gslot >= 0
        module_scatter = sp.csc_matrix((np.ones(int(ok.sum())), (gslot[ok], col[ok])),
                                       shape=(nnz_h, 196 * M))
    return HessianPattern(free=free, indptr=indptr, indices=indices, scatter=scatter,
                          incidence=incidence, ends=ends, template=template,
                          module_scatter=module_scatter)


def hessian(x, network: Network, sc: SpringConstants, pattern: HessianPattern,
            psd: bool = False) -> sp.csc_matrix:
    """Reduced Hessian d2E/dx2 over the free dofs, (F, F) CSC, symmetric (``psd``: the
    PSD model, see ``spring_hessian_blocks`` and ``module_parts``)."""
    K = spring_hessian_blocks(x, network, sc, psd=psd)          # (S, 2, 2)
    H = _assemble(pattern, K[:, 0, 0], K[:, 0, 1], K[:, 1, 1])
    if sc.has_module_term:
        mp = module_parts(x, sc, psd=psd)
        H.data = H.data + _matvec(_module_map(pattern), mp.blocks.ravel())
    return H


def _module_map(pattern: HessianPattern) -> sp.csc_matrix:
    if pattern.module_scatter is None:
        raise ValueError("the spring constants have a per-module term but the Hessian pattern "
                         "was built without it: hessian_pattern(network, modules=True)")
    return pattern.module_scatter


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
    __slots__ = ("E", "g", "gfull", "l", "blocks", "nx", "ny", "module_blocks", "_pattern",
                 "_H")

    def __init__(self, E, g, gfull, l, blocks, nx, ny, pattern, module_blocks=None):
        self.E, self.g, self.gfull, self.l = E, g, gfull, l
        self.blocks, self.nx, self.ny = blocks, nx, ny
        self.module_blocks = module_blocks   # (M, 14, 14) of the per-module term, or None
        self._pattern, self._H = pattern, None

    @property
    def H(self) -> sp.csc_matrix:
        if self._H is None:
            self._H = assemble_blocks(self._pattern, self.blocks)
            if self.module_blocks is not None:
                self._H.data = self._H.data + _matvec(_module_map(self._pattern),
                                                      self.module_blocks.ravel())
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
        c = tension_over_length(k, l0, l)
        with np.errstate(divide="ignore", invalid="ignore"):
            w = np.where(l > 0, (k - c) / l2, 0.0)
            nx = np.where(l > 0, dx / l, 0.0)
            ny = np.where(l > 0, dy / l, 0.0)
    gfull = _matvec(pattern.incidence, np.concatenate([c * dx, c * dy]))
    wx = w * dx
    blocks = np.concatenate([wx * dx + c, wx * dy, w * dy * dy + c])
    gb = None
    if sc.has_module_term:
        xx = X.reshape(-1, 2)
        mp = module_parts(xx, sc)           # one pass for E, gradient and blocks
        E += mp.E
        g2 = gfull.reshape(-1, 2)
        _add_module_gradient(g2, mp, sc)
        gb = mp.blocks
    return State(E, gfull[pattern.free], gfull, l, blocks, nx, ny, pattern, gb)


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

