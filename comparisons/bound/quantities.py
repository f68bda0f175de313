"""Per-sensor quantities of a solved spring model, in the FEM reference's names and units.

For sensor j of module m (arrays (M, 6) unless stated):
- ``rel_position`` (M, 6, 2) [mm]: sensor node minus module centre; ``radius`` (M,) [mm]
- ``membrane_strain``: mean engineering strain of the two membrane springs at the node
- ``hoop_force`` [N]: mean tension of those two membrane springs (the FEM's hoop stress x
  wall x depth over the sensor arc)
- ``internal_force`` [N]: compression of the module's internal spring to the node (> 0
  squeezed; pneumatic model: the radial load of its air and core there), at attached
  sensors; NaN at free ones (the FEM has no internal spring: it is compared with the FEM's
  contact force there, its nearest counterpart)
- ``contact_force`` [N]: the push the module transmits through the node to what is attached
  there (neighbour or sleeve), along the outward radial direction: the radial part of
  the sum of the module's three spring forces on the node; NaN where nothing is attached
- ``output``: Eq. (1)
- ``stretch_force`` (M, 6, 2) [N]: Eq. (1)'s stretch vector (``sensors.stretch_term`` of the
  membrane tensions, the parameters' sigma weighting); compared as the length of the vector
  difference
- ``squeeze_force`` [N]: the normal squeeze, the force the attached body (neighbour, link,
  sleeve) exerts on the sensor node along the module's outward normal, compression positive
  (``sensors.normal_squeeze``); 0 at free sensors. Defined at every sensor on both sides
- ``sensor_class``: 0 facing a neighbour, 1 free, 2 facing the sleeve
NaN marks "not defined here" on both sides alike; the metrics skip those entries.

``fem_quantities`` gives the same names from a FEM record (fem.json) with no fitted
parameter: positions and radius from the deformed outer boundary, membrane strain over the
sensor sector, hoop force, contact force at bonded sensors (compression > 0), and Eq. (1) on
the FEM's forces: the stretch term with membrane edge j's tension taken as the mean hoop
force of arcs j and j+1 (sigma weighting over the module's arcs), the compression term
A max(squeeze, 0) (the physical reading of "compression"; ``compare.output_error_by_A``
compares it with every spring-model reading over A in [0, 3]). A and sigma come from the same
parameters on both sides and are never fitted.
"""
from __future__ import annotations

import numpy as np

from spring_model.network import Network
from spring_model.params import Params
from spring_model.physics import spring_constants, spring_forces, spring_geometry
from spring_model.sensors import (interior_load, sensor_parts, sensor_readings, squeeze_force,
                                  stretch_term)

CLASSES = ("neighbour", "free", "sleeve")
QUANTITIES = ("rel_position", "radius", "membrane_strain", "hoop_force", "internal_force",
              "contact_force", "output", "stretch_force", "squeeze_force")
UNITS = {"rel_position": "mm", "radius": "mm", "membrane_strain": "-", "hoop_force": "N",
         "internal_force": "N", "contact_force": "N", "output": "Eq. 1 units (N)",
         "stretch_force": "N", "squeeze_force": "N"}


def sensor_classes(network: Network) -> np.ndarray:
    cls = np.ones(network.neighbour.shape, dtype=int)
    cls[network.neighbour >= 0] = 0
    cls[network.on_sleeve] = 2
    return cls


_BEHIND = (np.arange(6) - 1) % 6      # a[:, _BEHIND] = np.roll(a, 1, axis=1), cheaper


def fitted_quantities(x: np.ndarray, network: Network, levels, params: Params,
                      sc=None) -> dict:
    """The calibration's quantities only (``calibrate.QUANTITIES_FITTED``: rel_position,
    radius, membrane_strain, hoop_force, stretch_force, squeeze_force), equal to
    ``spring_quantities``'s, without the Eq. (1) output and readings (which the fit never
    reads). ``sc``: the spring constants at ``levels`` and ``params``, if already at hand."""
    sc = spring_constants(network, levels, params) if sc is None else sc
    f = spring_forces(x, network, sc)
    _, l = spring_geometry(x, network)
    P = x[network.perimeter]
    rel = P - x[network.centre][:, None, :]
    fm = f[network.membrane]
    strain_e = l[network.membrane] / sc.l0[network.membrane] - 1.0     # edge j: j -> j+1
    return {"rel_position": rel, "radius": np.linalg.norm(rel, axis=-1).mean(axis=1),
            "membrane_strain": 0.5 * (strain_e + strain_e[:, _BEHIND]),
            "hoop_force": 0.5 * (fm + fm[:, _BEHIND]),
            "stretch_force": stretch_term(fm, P, params.sensor.weighting),
            "squeeze_force": squeeze_force(x, network, sc, f)}


def spring_quantities(x: np.ndarray, network: Network, levels, params: Params) -> dict:
    sc = spring_constants(network, levels, params)
    fit = fitted_quantities(x, network, levels, params, sc=sc)
    f = spring_forces(x, network, sc)
    P = x[network.perimeter]
    rel = fit["rel_position"]
    rad_len = np.linalg.norm(rel, axis=-1)
    rhat = rel / rad_len[..., None]
    fm = f[network.membrane]                                   # edge j: node j -> j+1
    f_int = interior_load(x, network, sc, f)                   # the internal spring's load
    fi = np.einsum("mjk,mjk->mj", f_int, rhat)                 # its tension along rhat
    # Force of the module on its node j: its interior (internal spring, or air and core)
    # pushes with -f_int; membrane edges j and j-1 pull it toward nodes j+1 and j-1.
    u_next = np.roll(P, -1, axis=1) - P
    u_prev = np.roll(P, 1, axis=1) - P
    u_next /= np.linalg.norm(u_next, axis=-1, keepdims=True)
    u_prev /= np.linalg.norm(u_prev, axis=-1, keepdims=True)
    on_node = (-f_int + fm[..., None] * u_next
               + np.roll(fm, 1, axis=1)[..., None] * u_prev)
    cls = sensor_classes(network)
    free = cls == 1
    contact = np.where(free, np.nan, np.einsum("mjk,mjk->mj", on_node, rhat))
    rd = sensor_readings(x, network, levels, params)
    st_parts, c_parts = sensor_parts(x, network, levels, params)
    return {"stretch_abs": st_parts[params.sensor.weighting], "compression_parts": c_parts,
            **fit,
            "internal_force": np.where(free, np.nan, -fi), "contact_force": contact,
            "output": rd.output, "stretch_force": rd.stretch,
            "squeeze_force": rd.squeeze, "sensor_class": cls}


def fem_arrays(rec: dict) -> dict:
    """The FEM record's per-sensor values as arrays (M, 6) / (M, 6, 2) / (M,)."""
    mods = rec["modules"]
    g = lambda k: np.array([[s[k] for s in m["sensors"]] for m in mods], dtype=float)
    return {"centre": np.array([m["center"] for m in mods], float),
            "radius": np.array([m["radius"] for m in mods], float),
            "position": g("position"), "membrane_strain": g("membrane_strain"),
            "hoop_force": g("hoop_force"), "contact_force": g("contact_force"),
            "squeeze_force": g("squeeze_force"),
            "pressure": np.array([m["pressure"] for m in mods], float)}


def fem_stretch(hoop, P, weighting) -> np.ndarray:
    """Eq. (1)'s stretch vector (M, 6, 2) [N] on FEM forces: edge j's tension = the mean hoop
    force of arcs j and j+1."""
    return stretch_term(0.5 * (hoop + np.roll(hoop, -1, axis=1)), P, weighting)


def fem_output(hoop, squeeze, P, sensor_params) -> np.ndarray:
    """Eq. (1) on FEM forces, the physical reading: |stretch(edge tensions = mean hoop of arcs
    j, j+1)| + A max(q, 0), q the FEM's normal squeeze (compression only; a patch in tension
    does not count as compression)."""
    st = fem_stretch(hoop, P, sensor_params.weighting)
    return np.linalg.norm(st, axis=-1) + sensor_params.A * np.maximum(squeeze, 0.0)


def fem_quantities(rec: dict, network: Network, params: Params) -> dict:
    """FEM quantities under the spring model's names (see the module docstring)."""
    a = fem_arrays(rec)
    cls = sensor_classes(network)
    free = cls == 1
    if a["membrane_strain"].shape != cls.shape:
        raise ValueError(f"FEM record has {a['membrane_strain'].shape[0]} modules, the network "
                         f"{cls.shape[0]}")
    fc = np.where(free, np.nan, a["contact_force"])
    st = fem_stretch(a["hoop_force"], a["position"], params.sensor.weighting)
    return {"stretch_abs": np.linalg.norm(st, axis=-1),
            "rel_position": a["position"] - a["centre"][:, None, :], "radius": a["radius"],
            "membrane_strain": a["membrane_strain"], "hoop_force": a["hoop_force"],
            "internal_force": fc, "contact_force": fc,
            "output": fem_output(a["hoop_force"], a["squeeze_force"], a["position"],
                                 params.sensor),
            "stretch_force": st, "squeeze_force": a["squeeze_force"], "sensor_class": cls}
