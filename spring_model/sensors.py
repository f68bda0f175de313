"""Strain sensor model, paper Eq. (1), vectorised over all modules and sensors.

For sensor j of module alpha (node v):
    stretch     = k_m ( sum_{e in CCW} sigma(e) (l_e - l_e^rest) u_j
                      + sum_{f in CW}  sigma(f) (l_f - l_f^rest) v_j )
    compression = A ( k_i^beta (l^beta - l^beta,rest) lhat^beta
                    + k_i^alpha (l^alpha - l^alpha,rest) lhat^alpha )
    output      = |stretch| + |compression|
CCW half: the 3 membrane edges from v counter-clockwise to the opposite node; CW: the other
3. u_j, v_j: unit vectors along the two membrane edges at v (towards sensor j+1, j-1).
lhat: unit vector from a module's centre to v. beta: the module attached at v; where v is on
the sleeve, the sleeve's pull takes beta's place (sum over the two sleeve springs at v of
f (unit vector from the other end to v), the same sign convention as beta's term); with
nothing attached the compression term is 0 (paper: "A ... is zero if no neighbor is present").

Three readings of the compression term (``[sensor] compression``):

- "vector" adds the two force vectors as Eq. (1) is written: at an equilibrium node this is
  minus the net membrane pull on the node, so equal squeezes cancel and it measures the
  imbalance, which a deflating neighbour raises as much as an inflating one.
- "magnitude" adds |k_i (l - r)| of both sides: the two internal springs' loads, whatever
  their sign.
- "squeeze" is A max(q, 0), q the normal squeeze: the force F_o that whatever is attached at
  the node (the neighbour's internal and membrane springs in shared mode, the magnet link,
  the sleeve springs) exerts on it, along the module's outward normal n there, compression
  positive: q = -F_o . n. n bisects the outward normals of the module's two membrane edges
  at the node. A neighbour pulling the node outwards (q < 0) adds nothing; with nothing
  attached q = 0. The FEM comparison measures the same normal force.

On the pneumatic model (``[module] model = "pneumatic"``) there are no internal springs:
k_i (l - r) lhat is replaced by what it stands for, the module interior's load on the node,
dE/dP_j of its air and core (pressure times the node's share of the perimeter's area change,
plus any core contact). "vector" then adds the two interiors' loads (their imbalance, as on
the spring model), "magnitude" their sizes (chiefly the two pressures, not a contact force);
"squeeze" is the contact force itself (the neighbour's membrane and air acting on the node)
and is the reading that carries Eq. (1)'s compression on this model.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .network import SLEEVE, Network
from .params import Params
from .physics import (pneumatic_parts, pneumatic_state, spring_constants, spring_forces,
                      spring_geometry)

# sigma(e) for the edges at distance 0, 1, 2 (in membrane edges) from the sensor.
# linear: weight 1 at the sensor falling to 0 at the opposite node (3 edges away),
# averaged over each edge: (1 + 2/3)/2, (2/3 + 1/3)/2, (1/3 + 0)/2.
SIGMA = {
    "linear": np.array([5 / 6, 1 / 2, 1 / 6]),
    "unweighted": np.array([1.0, 1.0, 1.0]),
    "local": np.array([1.0, 0.0, 0.0]),
}


@dataclass(frozen=True)
class SensorReadings:
    """Sensor model outputs (simulator units: N-like, from Eq. 1).

    output : (M, 6) |stretch| + |compression| per sensor
    stretch : (M, 6, 2) stretch term vector [N]
    compression : (M, 6, 2) compression term vector [N] (vector mode; zero rows where free)
    compression_magnitude : (M, 6) |compression term| as used in ``output``
    squeeze : (M, 6) normal squeeze q [N] (compression > 0; 0 where nothing is attached),
        whatever the compression mode
    membrane_strain : (M, 6) mean engineering strain of the two membrane springs at the node
    module_strain : (M,) mean output of each module's 6 sensors (the paper's epsilon_i)
    pressure : (M,) each module's gauge pressure p - p_atm [kPa] (the hardware's pressure
        sensor; absolute = this + [module] ambient_pressure); NaN on the spring model, which
        has no air
    """
    output: np.ndarray
    stretch: np.ndarray
    compression: np.ndarray
    compression_magnitude: np.ndarray
    squeeze: np.ndarray
    membrane_strain: np.ndarray
    module_strain: np.ndarray
    pressure: np.ndarray


def _ahead(a, k: int):
    """a[:, (j + k) % 6], i.e. np.roll(a, -k, axis=1) over a module's 6 nodes, by indexing
    (roll's overhead dominates on these small arrays)."""
    return a[:, _AHEAD[k % 6]]


_AHEAD = [(np.arange(6) + k) % 6 for k in range(6)]


def _unit(v):
    n = np.sqrt((v * v).sum(axis=-1, keepdims=True))      # = np.linalg.norm, less overhead
    return np.divide(v, n, out=np.zeros_like(v), where=n > 0)


def stretch_term(edge_tension: np.ndarray, P: np.ndarray, weighting: str) -> np.ndarray:
    """Eq. (1)'s stretch vector (M, 6, 2) [N] from the tension of membrane edge j (node j to
    j+1), (M, 6) [N], and the sensor positions P (M, 6, 2). The spring model passes
    k_m (l - l_rest); the FEM comparison passes its hoop forces."""
    w = SIGMA[weighting]
    ccw = sum(w[d] * _ahead(edge_tension, d) for d in range(3))    # edges j..j+2
    cw = sum(w[d] * _ahead(edge_tension, -1 - d) for d in range(3))  # edges j-1..j-3
    u = _unit(_ahead(P, 1) - P)
    v = _unit(_ahead(P, -1) - P)
    return ccw[..., None] * u + cw[..., None] * v


def _node_sum(index: np.ndarray, vec: np.ndarray, n: int) -> np.ndarray:
    """(n, 2) sum of the rows of ``vec`` (K, 2) by node ``index`` (K,): np.add.at's result,
    by bincount (~10x faster on the consensus loop's arrays)."""
    return np.stack([np.bincount(index, weights=vec[:, k], minlength=n) for k in (0, 1)],
                    axis=1)


def outward_normals(P: np.ndarray) -> np.ndarray:
    """Unit outward normals (M, 6, 2) at the perimeter nodes P (M, 6, 2) of CCW hexagons: the
    normalised sum of the outward normals of the two membrane edges at each node (the radial
    direction of a regular hexagon; it stays outward at a reflex node)."""
    t_in = _unit(P - _ahead(P, -1))       # edge j-1 -> j
    t_out = _unit(_ahead(P, 1) - P)     # edge j -> j+1
    n = np.stack([t_in[..., 1] + t_out[..., 1], -(t_in[..., 0] + t_out[..., 0])], axis=-1)
    return _unit(n)


def normal_squeeze(x: np.ndarray, network: Network, f: np.ndarray,
                   interior: np.ndarray | None = None) -> np.ndarray:
    """q (M, 6) [N]: minus the outward-normal component of the force that the springs not
    belonging to the module (neighbour's internal and membrane springs, links, sleeve) and
    the neighbours' interiors exert on its sensor node, at positions x (N, 2) and spring
    tensions f (S,) [N]. A module owns its internal and membrane springs, the boundary
    springs on its membrane edges and its interior: ``interior`` (M, 6, 2), the force of each
    module's air and core on its perimeter nodes [N] (pneumatic model; None: none)."""
    a, b = network.springs[:, 0], network.springs[:, 1]
    e = _unit(x[b] - x[a])
    pull = f[:, None] * e                          # force on a; -pull on b
    total = _node_sum(np.concatenate([a, b]), np.concatenate([pull, -pull]), len(x))
    if interior is not None:
        total = total + _node_sum(network.perimeter.ravel(), interior.reshape(-1, 2), len(x))
    own = -pull[network.internal]                  # internal spring centre -> node (end b)
    own = own + pull[network.membrane]             # edge j: node j -> j+1 (end a)
    own = own - _ahead(pull[network.membrane], -1)   # edge j-1: node j-1 -> j (end b)
    if len(network.boundary):
        m, j = np.divmod(network.outer_edges - network.membrane[0, 0], 6)
        bd = np.zeros(network.membrane.shape + (2,))
        bd[m, j] = pull[network.boundary]
        own = own + bd - _ahead(bd, -1)
    if interior is not None:
        own = own + interior
    F_other = total[network.perimeter] - own
    n = outward_normals(x[network.perimeter])
    return -np.einsum("mjk,mjk->mj", F_other, n)


def interior_load(x: np.ndarray, network: Network, sc, f: np.ndarray | None = None):
    """(M, 6, 2) [N] each module interior's load at its sensor nodes, dE_interior/dP_j: the
    internal spring's k_i (l - r) lhat (spring model) or the air's and the core's
    (pneumatic model). The force on the node is minus this. ``f``: the spring tensions, if
    at hand."""
    if sc.pneumatic is not None:
        return pneumatic_parts(x, sc.pneumatic, hessian=False).grad[:, :6]
    f = spring_forces(x, network, sc) if f is None else f
    lhat = _unit(x[network.perimeter] - x[network.centre][:, None, :])
    return f[network.internal][..., None] * lhat


def attached_sensors(network: Network) -> np.ndarray:
    """(M, 6) bool: a neighbour or the sleeve is attached at the sensor."""
    return (network.neighbour >= 0) | network.on_sleeve


def squeeze_force(x: np.ndarray, network: Network, sc, f: np.ndarray | None = None,
                  f_int: np.ndarray | None = None) -> np.ndarray:
    """The normal squeeze q (M, 6) [N] (``normal_squeeze`` with the modules' interiors),
    0 at free sensors. ``f``, ``f_int``: the spring tensions and ``interior_load``, if at
    hand."""
    f = spring_forces(x, network, sc) if f is None else f
    interior = None
    if sc.pneumatic is not None:
        interior = -(interior_load(x, network, sc) if f_int is None else f_int)
    return normal_squeeze(x, network, f, interior) * attached_sensors(network)


@dataclass(frozen=True)
class _Terms:
    """Everything Eq. (1) needs at one state, before a weighting or a reading is chosen."""
    edge_tension: np.ndarray      # (M, 6) k_m (l - l_rest) of membrane edge j [N]
    P: np.ndarray                 # (M, 6, 2) sensor positions [mm]
    f_int: np.ndarray             # (M, 6, 2) own interior's load at the node [N]
    f_beta: np.ndarray            # (M, 6, 2) the attached body's (neighbour's or sleeve's)
    attached: np.ndarray          # (M, 6) bool
    squeeze: np.ndarray           # (M, 6) normal squeeze q [N]
    membrane_strain: np.ndarray   # (M, 6)
    pressure: np.ndarray          # (M,) gauge pressure [kPa], NaN without air


def _terms(x, network: Network, levels, params: Params, squeeze: bool = True) -> _Terms:
    """``squeeze=False``: leave the normal squeeze out (NaN), for readings that do not use it
    (it needs its own pass over every spring)."""
    km = params.module.k_membrane
    sc = spring_constants(network, levels, params)
    f = spring_forces(x, network, sc)                        # tension [N]
    _, l = spring_geometry(x, network)
    P = x[network.perimeter]                                  # (M, 6, 2)
    ext = l[network.membrane] - sc.l0[network.membrane]       # (M, 6) edge j: node j -> j+1

    pressure = np.full(network.n_modules, np.nan)
    if sc.pneumatic is not None:
        pressure = 1e3 * pneumatic_state(x, sc.pneumatic)[0]     # MPa -> kPa
    f_int = interior_load(x, network, sc, f)                    # (M, 6, 2)
    nb = network.neighbour
    has_nb = nb >= 0
    jj = np.broadcast_to((np.arange(6) + 3) % 6, nb.shape)
    f_beta = np.zeros_like(f_int)
    f_beta[has_nb] = f_int[nb[has_nb], jj[has_nb]]
    if network.has_sleeve:
        s = network.springs[network.kind == SLEEVE]
        fs = f[network.kind == SLEEVE][:, None] * _unit(x[s[:, 1]] - x[s[:, 0]])
        # at b: f * unit(b - a); at a: f * unit(a - b)
        node_term = _node_sum(np.concatenate([s[:, 1], s[:, 0]]), np.concatenate([fs, -fs]),
                              len(x))
        f_beta[network.on_sleeve] = node_term[network.perimeter[network.on_sleeve]]
    attached = has_nb | network.on_sleeve
    strain_e = l[network.membrane] / sc.l0[network.membrane] - 1.0
    return _Terms(edge_tension=km * ext, P=P, f_int=f_int, f_beta=f_beta, attached=attached,
                  squeeze=(squeeze_force(x, network, sc, f, f_int) if squeeze
                           else np.full(attached.shape, np.nan)),
                  membrane_strain=0.5 * (strain_e + _ahead(strain_e, -1)),
                  pressure=pressure)


def _compression(t: _Terms, mode: str, A: float) -> np.ndarray:
    """|compression term| (M, 6) of Eq. (1) in reading ``mode``."""
    if mode == "vector":
        return A * np.linalg.norm(t.f_int + t.f_beta, axis=-1) * t.attached
    if mode == "squeeze":
        return A * np.maximum(t.squeeze, 0.0)
    return A * (np.linalg.norm(t.f_int, axis=-1) + np.linalg.norm(t.f_beta, axis=-1)) * t.attached


def sensor_readings(x: np.ndarray, network: Network, levels, params: Params) -> SensorReadings:
    """Eq. (1) at every sensor of every module, at positions x (N, 2) and levels (M,)."""
    sp = params.sensor
    t = _terms(x, network, levels, params)
    stretch = stretch_term(t.edge_tension, t.P, sp.weighting)
    comp_vec = sp.A * (t.f_int + t.f_beta) * t.attached[..., None]
    comp_mag = _compression(t, sp.compression, sp.A)
    output = np.linalg.norm(stretch, axis=-1) + comp_mag
    return SensorReadings(output=output, stretch=stretch, compression=comp_vec,
                          compression_magnitude=comp_mag, squeeze=t.squeeze,
                          membrane_strain=t.membrane_strain,
                          module_strain=output.mean(axis=1), pressure=t.pressure)


def sensor_output(x: np.ndarray, network: Network, levels, params: Params) -> np.ndarray:
    """Eq. (1)'s output (M, 6), equal to ``sensor_readings(...).output``, computing only the
    terms of the parameters' reading (the loops of consensus and actuation read nothing else)."""
    sp = params.sensor
    t = _terms(x, network, levels, params, squeeze=sp.compression == "squeeze")
    stretch = stretch_term(t.edge_tension, t.P, sp.weighting)
    return np.linalg.norm(stretch, axis=-1) + _compression(t, sp.compression, sp.A)


def sensor_parts(x: np.ndarray, network: Network, levels, params: Params):
    """Eq. (1)'s two parts for every reading at once: ({weighting: |stretch| (M, 6)},
    {compression: |compression term| at A = 1 (M, 6)}); output = |stretch| + A part."""
    from .params import COMPRESSIONS
    t = _terms(x, network, levels, params)
    st = {w: np.linalg.norm(stretch_term(t.edge_tension, t.P, w), axis=-1) for w in SIGMA}
    return st, {c: _compression(t, c, 1.0) for c in COMPRESSIONS}
