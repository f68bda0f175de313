"""Membrane material: compressible neo-Hookean matrix plus a hoop fabric term (plane strain).

Strain energy per reference volume [MPa = N/mm^2], with F the 2x2 in-plane deformation
gradient, F_33 = 1 (plane strain), C = F^T F, J = det F, I1 = tr C + 1:

    W = mu/2 (I1 - 3 - 2 ln J) + lam/2 (ln J)^2                      matrix (Ecoflex)
      + k_f [ e^2/2 + beta e^3/3 ],   e = <sqrt(a0 . C a0) - 1>_+       fabric, hoop a0

The fabric carries tension only (it buckles in compression). Its nominal tension in a
pulled strip is k_f (e + beta e^2): with beta > 0 it stiffens mildly, which offsets the
matrix's softening so that the strip's force-stretch is linear within ~1.5 % of the
final force up to a 1.85x stretch (paper Fig. 2c, "close to linear"); a plain neo-Hookean
strip deviates by ~25 % and a plain neo-Hookean ring has a pressure limit point.

Parameter sources
- mu = 0.03 MPa: initial shear modulus of Ecoflex 00-50 (Smooth-On datasheet: 100 %
  modulus 0.083 MPa; published fits of its neo-Hookean shear modulus 0.025-0.035 MPa).
- nu = 0.45: a compressible stand-in for the nearly incompressible silicone (keeps P2
  displacement elements free of locking; checked against the Lame and finite-strain ring
  solutions in tests/fem_reference/test_fem_closed_forms.py).
- k_f = 0.1 MPa, beta = 0.35 [ours]: the embedded spandex/latex fabric smeared over the
  wall thickness. The paper gives no fabric data; k_f is the order that makes the fabric
  carry ~2/3 of the membrane's small-strain stiffness, beta was fitted for the linearity
  above. Both are ours and are the first candidates for calibration against Fig. 2e.
- Contact patch (magnet pair in silicone): matrix only, mu x 10 [ours]. Sleeve: matrix only,
  mu_sleeve chosen in ``fem_reference.problem`` from the spring model's sleeve stiffness.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

P_ATM = 0.101325   # atmospheric pressure [MPa]
DEPTH = 84.0       # out-of-plane depth of a module [mm] (paper Sec. III: 84 mm height)


@dataclass(frozen=True)
class Material:
    mu: float = 0.03        # [MPa]
    nu: float = 0.45        # [-]
    k_f: float = 0.1        # [MPa]
    beta: float = 0.35      # [-]
    patch_factor: float = 10.0  # patch shear modulus / mu [-]

    @property
    def lam(self) -> float:
        """Lame's first parameter [MPa]."""
        return 2 * self.mu * self.nu / (1 - 2 * self.nu)


def energy_ufl(F, a0, mu, lam, k_f, beta):
    """W(F) as a UFL expression; mu, lam, k_f may be fields (DG0), a0 a unit vector field."""
    import ufl
    C = F.T * F
    J = ufl.det(F)
    I1 = ufl.tr(C) + 1
    W = mu / 2 * (I1 - 3 - 2 * ufl.ln(J)) + lam / 2 * ufl.ln(J) ** 2
    lf = ufl.sqrt(ufl.dot(a0, C * a0))
    e = lf - 1
    Wf = k_f * (e ** 2 / 2 + beta * e ** 3 / 3)
    return W + ufl.conditional(ufl.gt(e, 0), Wf, 0)


# Principal-stretch form (axisymmetric ring / strip checks): lr radial, lt hoop (fabric).
def nominal_stresses(lr, lt, m: Material):
    """(P_r, P_t) = dW/d(lr, lt) [MPa] for a diagonal F = diag(lr, lt) (plane strain)."""
    J = lr * lt
    Pr = m.mu * (lr - 1 / lr) + m.lam * np.log(J) / lr
    e = np.maximum(lt - 1, 0)
    Pt = m.mu * (lt - 1 / lt) + m.lam * np.log(J) / lt + m.k_f * (e + m.beta * e ** 2)
    return Pr, Pt
