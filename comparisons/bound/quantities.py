"""Per-sensor quantities of a solved spring model, in the FEM reference's names and units.

For sensor j of module m (arrays (M, 6) unless stated):
- ``rel_position`` (M, 6, 2) [mm]: sensor node minus module centre; ``radius`` (M,) [mm]
- ``membrane_strain``: mean engineering strain of the two membrane springs at the node
- ``hoop_force`` [N]: mean tension of those two membrane springs (the FEM's hoop stress x
  wall x depth over the sensor arc)
- ``internal_force`` [N]: tension of the module's internal spring to the node (< 0 squeezed)
- ``contact_force`` [N]: the push the module transmits through the node to what is attached
  there (neighbour or sleeve), along the outward radial direction: the radial part of
  the sum of the module's three spring forces on the node; 0 where nothing is attached
- ``output``: Eq. (1)
- ``sensor_class``: 0 facing a neighbour, 1 free, 2 facing the sleeve
"""
from __future__ import annotations

import numpy as np

from spring_model.network import Network
from spring_model.params import Params
from spring_model.physics import spring_constants, spring_forces, spring_geometry
from spring_model.sensors import sensor_readings

CLASSES = ("neighbour", "free", "sleeve")
QUANTITIES = ("radius", "membrane_strain", "hoop_force", "internal_force", "contact_force",
              "output")


def sensor_classes(network: Network) -> np.ndarray:
    cls = np.ones(network.neighbour.shape, dtype=int)
    cls[network.neighbour >= 0] = 0
    cls[network.on_sleeve] = 2
    return cls


def spring_quantities(x: np.ndarray, network: Network, levels, params: Params) -> dict:
    sc = spring_constants(network, levels, params)
    f = spring_forces(x, network, sc)
    d, l = spring_geometry(x, network)
    P = x[network.perimeter]
    C = x[network.centre]
    rel = P - C[:, None, :]
    rad_len = np.linalg.norm(rel, axis=-1)
    rhat = rel / rad_len[..., None]
    fm = f[network.membrane]                                   # edge j: node j -> j+1
    hoop = 0.5 * (fm + np.roll(fm, 1, axis=1))
    fi = f[network.internal]
    # Force of the module's springs on its node j: internal spring pulls it to the centre
    # with tension fi; membrane edges j and j-1 pull it toward nodes j+1 and j-1.
    u_next = np.roll(P, -1, axis=1) - P
    u_prev = np.roll(P, 1, axis=1) - P
    u_next /= np.linalg.norm(u_next, axis=-1, keepdims=True)
    u_prev /= np.linalg.norm(u_prev, axis=-1, keepdims=True)
    on_node = (-fi[..., None] * rhat + fm[..., None] * u_next
               + np.roll(fm, 1, axis=1)[..., None] * u_prev)
    cls = sensor_classes(network)
    contact = np.einsum("mjk,mjk->mj", on_node, rhat) * (cls != 1)
    rd = sensor_readings(x, network, levels, params)
    return {"rel_position": rel, "radius": rad_len.mean(axis=1),
            "membrane_strain": rd.membrane_strain, "hoop_force": hoop,
            "internal_force": fi, "contact_force": contact, "output": rd.output,
            "sensor_class": cls}
