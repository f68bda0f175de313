"""The paper's equilibrium solver: ``scipy.optimize.least_squares`` (TRF) on the residuals
sqrt(k) (l - l0) with an explicit sparse CSR Jacobian, the anchor node removed from the
unknowns and one extra residual holding the anchor edge at 0 deg (the public gauge)."""
from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
from scipy.optimize import least_squares

from . import physics
from .network import Network
from .params import Params


def trf_minimise(network: Network, x0, sc, gtol: float, max_iterations: int, params: Params):
    """The paper's solver: least_squares TRF with an explicit sparse Jacobian."""
    a, s = network.anchor, network.anchor_edge_node
    keep = np.ones(2 * network.n_nodes, dtype=bool)
    keep[[2 * a, 2 * a + 1]] = False
    cols = np.flatnonzero(keep)
    base = x0.reshape(-1).copy()
    w = math.sqrt(params.module.k_membrane) * params.module.membrane_rest_length

    def embed(z):
        y = base.copy()
        y[cols] = z
        return y.reshape(-1, 2)

    def fun(z):
        x = embed(z)
        d = x[s] - x[a]
        return np.append(physics.residuals(x, network, sc), w * math.atan2(d[1], d[0]))

    def jac(z):
        x = embed(z)
        J = physics.residual_jacobian(x, network, sc)[:, cols]
        d = x[s] - x[a]
        l2 = d @ d
        row = sp.csr_matrix(([-w * d[1] / l2, w * d[0] / l2],
                             ([0, 0], [np.searchsorted(cols, 2 * s),
                                       np.searchsorted(cols, 2 * s + 1)])),
                            shape=(1, len(cols)))
        return sp.vstack([J, row], format="csr")

    # TRF with the sparse Jacobian (tr_solver lsmr, as scipy picks for sparse J). Its steps are
    # accepted by comparing costs in float64, so it cannot certify max|dE/dx| below about
    # sqrt(eps E lambda): tight lsmr tolerances and Jacobian scaling get it to ~1e-6 N on the
    # 209 sheet; ftol and xtol at 1e-15 only stop it once it is at that floor.
    res = least_squares(fun, base[cols], jac=jac, method="trf", gtol=gtol, ftol=1e-15,
                        xtol=1e-15, x_scale="jac", max_nfev=max_iterations * 10,
                        tr_options={"atol": 1e-12, "btol": 1e-12})
    return embed(res.x), int(res.nfev), res.message
