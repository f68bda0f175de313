"""Central finite differences of the spring model's energy and gradient (for the tests that
check the exact derivatives against them)."""
import numpy as np

from spring_model import physics as P


def central_differences(x, net, sc, free, h=1e-6):
    """(dE/dx (2 N,), d(dE/dx)/dx over the ``free`` dofs (F, F)) by central differences of
    ``physics.energy`` and ``physics.gradient`` at positions x (N, 2), step h [mm]."""
    n = x.size
    fd_g = np.zeros(n)
    fd_H = np.zeros((len(free), len(free)))
    for i in range(n):
        xp, xm = x.reshape(-1).copy(), x.reshape(-1).copy()
        xp[i] += h
        xm[i] -= h
        fd_g[i] = (P.energy(xp.reshape(-1, 2), net, sc)
                   - P.energy(xm.reshape(-1, 2), net, sc)) / (2 * h)
    for c, i in enumerate(free):
        xp, xm = x.reshape(-1).copy(), x.reshape(-1).copy()
        xp[i] += h
        xm[i] -= h
        fd_H[:, c] = (P.gradient(xp.reshape(-1, 2), net, sc).reshape(-1)[free]
                      - P.gradient(xm.reshape(-1, 2), net, sc).reshape(-1)[free]) / (2 * h)
    return fd_g, fd_H
