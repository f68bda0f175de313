"""The expected discretisation error of the FEM sensor strains at mesh size h, scaled from
the mesh-convergence study (``studies.fem_convergence``) by its observed order."""
from __future__ import annotations

# Result of ``convergence_study()`` (sheet:2x1, level 0.5, h = 1, 0.5, 0.25) on dolfinx 0.5.2
# (``python -m foamsim.convergence_fem`` reproduces it); it labels every result with its
# expected mesh error.
STUDY = {"h": 1.0, "order": 1.77, "membrane_strain_error": 9.7e-4,
         "relative_error": 2.6e-3}


def error_estimate(h: float) -> dict:
    """Expected discretisation error of the sensor strains at mesh size h, scaled from STUDY."""
    f = (h / STUDY["h"]) ** STUDY["order"]
    return {"membrane_strain_abs": STUDY["membrane_strain_error"] * f,
            "membrane_strain_rel": STUDY["relative_error"] * f,
            "observed_order": STUDY["order"],
            "source": "fem_reference.convergence (sheet:2x1, level 0.5, h 1/0.5/0.25)"}
