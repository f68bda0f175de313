"""The fast solver's ``amg`` backend (petsc_linalg): the MUMPS-inertia certificate against
closed forms and a planted saddle on a 100k-module sheet; answers against CHOLMOD's."""
import warnings

import numpy as np
import pytest
import scipy.sparse as sp

from spring_model import layout as L
from spring_model import newton, petsc_linalg
from spring_model import physics as P
from spring_model.errors import ConvergenceError
from spring_model.network import build_network, lattice_positions, network_for
from spring_model.params import default_params
from spring_model.solvers import FastSolver, LinearAlgebra
from spring_model.equilibrium import lattice_guess, solve_equilibrium

pytestmark = pytest.mark.skipif(not petsc_linalg.available(),
                                reason="petsc4py with MUMPS is not installed")
PARAMS = default_params()


def test_inertia_closed_forms():
    n = 200
    # the 1-D Dirichlet Laplacian: eigenvalues 2 - 2 cos(k pi / (n + 1)) > 0
    T = sp.diags([-np.ones(n - 1), 2 * np.ones(n), -np.ones(n - 1)], [-1, 0, 1], format="csc")
    assert petsc_linalg.inertia(T) == (0, 0, n)
    # shifted by 2: eigenvalues -2 cos(k pi / (n + 1)), half of them negative
    assert petsc_linalg.inertia(T - 2 * sp.identity(n, format="csc")) == (n // 2, 0, n // 2)
    # the free (Neumann) Laplacian: one zero eigenvalue (constants), the rest positive
    N = T.tolil()
    N[0, 0] = N[n - 1, n - 1] = 1.0
    assert petsc_linalg.inertia(N.tocsc()) == (0, 1, n - 1)
    assert not petsc_linalg.positive_definite(N.tocsc())


def test_planted_saddle_on_a_100k_module_sheet_is_rejected():
    """On 100,254 modules: H0, the PSD model Hessian at the cold start plus a small shift,
    is positive definite by construction; H0 - c u u^T, u a smooth bump over ~1,000 x dofs
    with u.H0.u / u.u < c, has a negative Rayleigh quotient (so is not), while every diagonal
    entry stays positive (no pivot-free shortcut sees it)."""
    lay = L.square_sheet(100000)
    levels = np.random.default_rng(5).uniform(0.2, 0.8, lay.n_modules)
    net = network_for(lay, PARAMS, levels)
    pat = P.hessian_pattern(net)
    sc = P.spring_constants(net, levels, PARAMS)
    x0 = lattice_guess(net, levels, PARAMS)
    H = P.hessian(x0, net, sc, pat, psd=True)
    H0 = H + 1e-6 * float(H.diagonal().mean()) * sp.identity(H.shape[0], format="csc")
    assert H0.shape[0] > 8e5
    assert petsc_linalg.positive_definite(H0)
    # bump: x dofs of the nodes within 600 mm of the sheet's middle (24 m wide), cos^2
    ix = np.flatnonzero(pat.free % 2 == 0)                # the x unknowns
    xy = x0[pat.free[ix] // 2]
    mid = xy.mean(axis=0)
    d = np.linalg.norm(xy - mid, axis=1)
    u = np.zeros(H0.shape[0])
    u[ix] = np.where(d < 600.0, np.cos(0.5 * np.pi * d / 600.0) ** 2, 0.0)
    assert 500 < np.count_nonzero(u) < 5000
    q = float(u @ (H0 @ u)) / float(u @ u) ** 2
    us = sp.csc_matrix(u[:, None])
    Hs = (H0 - 1.5 * q * (us @ us.T)).tocsc()
    assert float(u @ (Hs @ u)) < 0                       # indefinite: the proof
    assert Hs.diagonal().min() > 0
    neg, zero, _ = petsc_linalg.inertia(Hs)
    assert neg >= 1 and not petsc_linalg.positive_definite(Hs)


def test_amg_and_cholmod_agree_on_definiteness():
    net = build_network(L.hex7())
    sc = P.spring_constants(net, np.full(7, 1.0), PARAMS)
    pat = P.hessian_pattern(net)
    H_bad = P.hessian(lattice_positions(net, 30.0), net, sc, pat)
    res = solve_equilibrium(net, np.full(7, 1.0), PARAMS)
    H_good = P.hessian(res.x, net, sc, pat)
    ws = FastSolver(net, backend="amg")
    la = LinearAlgebra("amg", ws._near_null)
    assert la.factor_spd(H_bad) is None
    F = la.factor_spd(H_good)
    rhs = np.arange(H_good.shape[0], dtype=float)
    x, status, _ = newton.pcg(lambda v: H_good @ v, F.solve, rhs, np.dot, 1e-10, 500)
    assert status == "converged"
    assert np.allclose(H_good @ x, rhs, rtol=0, atol=1e-7 * np.abs(rhs).max())


def test_amg_backend_answers_agree_with_cholmod():
    lay = L.sheet(19, 11)
    levels = L.bent_levels(lay)
    p = PARAMS.replace(solver={"gtol": 1e-9})
    net = network_for(lay, p, levels)
    a = solve_equilibrium(net, levels, p, workspace=FastSolver(net, backend="amg"))
    b = solve_equilibrium(net, levels, p)
    assert a.gradient_norm <= 1e-9
    assert np.abs(a.x - b.x).max() < 1e-6


def test_amg_backend_from_a_saddle_start_and_at_a_mechanism(monkeypatch):
    """From the hex7 line start (a saddle for the Cholesky path) the answer is a true
    minimum (dense eigenvalues), whether or not its path meets the saddle (the V-cycle
    breaks the line's symmetry at round-off); a hinge is refused."""
    from spring_model import solvers as S
    monkeypatch.setattr(S, "ESCAPE_DENSE_MAX", 0)        # LOBPCG, preconditioned by AMG
    net = build_network(L.hex7())
    x0 = lattice_positions(net, 38.0) * np.array([1.0, 0.0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the folded minimum: out of regime
        res = solve_equilibrium(net, np.full(7, 0.5), PARAMS, x0=x0,
                                workspace=FastSolver(net, backend="amg"))
    sc = P.spring_constants(net, np.full(7, 0.5), PARAMS)
    H = P.hessian(res.x, net, sc, P.hessian_pattern(net)).toarray()
    assert np.linalg.eigvalsh(H).min() > 0
    hinge = build_network(L.sheet(2, 1))
    with pytest.raises(ConvergenceError, match="mechanism"):
        solve_equilibrium(hinge, [0.3, 0.6], PARAMS, workspace=FastSolver(hinge, backend="amg"))


def test_cg_with_the_v_cycle_reports_an_indefinite_matrix():
    """CG on the squeezed hex7's indefinite Hessian, preconditioned by a V-cycle, reports
    negative curvature: never a Newton step."""
    net = build_network(L.hex7())
    sc = P.spring_constants(net, np.full(7, 1.0), PARAMS)
    H = P.hessian(lattice_positions(net, 30.0), net, sc, P.hessian_pattern(net))
    F = LinearAlgebra("amg", FastSolver(net, backend="amg")._near_null).factor_spd(
        H, certify=False)
    rng = np.random.default_rng(3)
    _, status, _ = newton.pcg(lambda v: H @ v, F.solve, rng.standard_normal(H.shape[0]),
                              np.dot, 1e-10, 500)
    assert status == "negative curvature"


def test_a_mechanism_is_refused_where_the_mumps_inertia_misses_its_zero_mode(monkeypatch):
    """With every CG to 1e-6 the hinge's path ends where Debian 12's MUMPS (its null-pivot
    detection) counts the zero mode (rotation about the shared node) as positive; Debian 13's
    finds it. The certificate tests M = H - floor instead of H on MUMPS, so the mechanism is
    refused on both."""
    hinge = build_network(L.sheet(2, 1))
    monkeypatch.setattr(newton, "cg_rtol", lambda gnorm: 1e-6)
    with pytest.raises(ConvergenceError, match="mechanism"):
        solve_equilibrium(hinge, [0.3, 0.6], PARAMS, workspace=FastSolver(hinge, backend="amg"))
