"""The hardware facts the FEM reference stands on, and its own assumed sleeve fabric.

No FEM input is derived from a spring-model output: the level s is defined by the
hardware's outer radius, the gas amount follows from it (``gas``), and the sleeve is a fabric
band with its own stated material.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

R_MIN = 27.0    # deflated outer radius [mm]: 54 mm diameter [paper Sec. III]
R_MAX = 50.0    # fully inflated outer radius [mm]: 100 mm diameter [paper Sec. III]


def hardware_radius(s, r_min: float = R_MIN, r_max: float = R_MAX):
    """r(s) = r_min + s (r_max - r_min) [mm]: a free module's outer radius at level s (paper
    Sec. III: 54 -> 100 mm diameter; linear in inflation time, Sec. IV-B)."""
    return r_min + np.asarray(s, dtype=float) * (r_max - r_min)


@dataclass(frozen=True)
class SleeveFabric:
    """The compliant sleeve around a cluster (paper Fig. 1a; no values printed): a fabric band
    meshed ``thickness`` thick (meshes.geometry.MeshSpec.sleeve_thickness), neo-Hookean with
    shear modulus ``mu`` [MPa] [assumed: a soft knit band, E' = 2 mu / (1 - nu) = 0.18 MPa at
    nu 0.45], at rest (unstretched) around the modules at the hardware radius of the levels the
    sleeve rests at (a configuration input), times ``rest_factor`` [assumed 1]."""
    mu: float = 0.05
    rest_factor: float = 1.0
