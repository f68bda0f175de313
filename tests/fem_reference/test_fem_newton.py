"""The Newton solver's parts: the contact tangent, the merged bordered pattern, reused
factorisations and the acceptance test."""
import numpy as np
import pytest
import scipy.sparse as sp
from petsc4py import PETSc

from fem_reference.contact import DELTA, fixed_normal_tangent, pair_forces, pair_tangent
from fem_reference.gas import gas_amount
from fem_reference.material import P_ATM
from fem_reference.run import build_model


def _pairs(seed, m=40, depth=(0.2, 3.0)):
    """m slave nodes penetrating a gently curved 4-node master chain (x, y in mm)."""
    rng = np.random.default_rng(seed)
    X5 = np.zeros((m, 5, 2))
    for k in range(m):
        R = 10 + rng.uniform(-1, 1)
        ang = np.linspace(-0.3, 0.3, 4) + rng.normal(0, 0.01, 4)
        X5[k, 1:] = np.column_stack([R * np.cos(ang), R * np.sin(ang)])
        xi = rng.uniform(0.05, 0.95)
        q = (1 - xi) * X5[k, 2] + xi * X5[k, 3]
        X5[k, 0] = q * (1 - rng.uniform(*depth) * DELTA / R)     # inside the outward normal
    return X5, rng.uniform(0.2, 0.5, m)


@pytest.mark.parametrize("depth", [(0.2, 0.8), (1.2, 3.0)])   # on the ramp, past it
def test_contact_tangent_is_the_derivative_of_the_contact_forces(depth):
    X5, Ls = _pairs(3, depth=depth)
    R, g, n = pair_forces(X5, Ls, 1.0, 1.0)
    assert np.all(g < 0)
    K = pair_tangent(X5, Ls, 1.0, 1.0)
    # directional derivatives along seeded random directions, by a 4th-order stencil
    rng = np.random.default_rng(4)
    for _ in range(3):
        V = rng.normal(size=X5.shape)
        h = 1e-5
        f = [pair_forces(X5 + s * h * V, Ls, 1.0, 1.0)[0].reshape(len(X5), 6)
             for s in (-2, -1, 1, 2)]
        dR = (f[0] - 8 * f[1] + 8 * f[2] - f[3]) / (12 * h)
        KV = np.einsum("mij,mj->mi", K, V.reshape(len(X5), 10))
        assert np.abs(KV - dR).max() <= 1e-5 * np.abs(dR).max()


def test_fixed_normal_tangent_is_the_penalty_stiffness_on_n():
    X5, Ls = _pairs(5, depth=(1.5, 4.0))        # past the ramp: stiffness kappa
    kap = 1.0
    K = fixed_normal_tangent(X5, Ls, 1.0, kap)
    R, g, n = pair_forces(X5, Ls, 1.0, kap)
    # slave-slave block: kappa L_s n n^T (hand derivation: R_s = -kappa (d - DELTA/2) L_s n)
    np.testing.assert_allclose(K[:, 0:2, 0:2], kap * Ls[:, None, None]
                               * n[:, :, None] * n[:, None, :], rtol=1e-12)
    # symmetric on (slave, e, e+1); no coupling to e-1 and e+2
    sq = K[:, :, [0, 1, 4, 5, 6, 7]]
    np.testing.assert_allclose(sq, np.transpose(sq, (0, 2, 1)), atol=1e-14)
    assert np.all(K[:, :, [2, 3, 8, 9]] == 0)
    # forces balance (no net force from a pair): sum over the three nodes is zero
    np.testing.assert_allclose(R.sum(axis=1), 0, atol=1e-15)


@pytest.fixture(scope="module")
def solved():
    """A sleeved 2-module sheet, inflated (penalty contact active)."""
    levels = np.array([0.3, 0.5])
    m = build_model("sheet:2x1", sleeve=True, h=1.5)
    m.solve(levels)
    assert m.contact.active > 0
    return m, levels


def _gas(m, levels):
    return gas_amount(levels, m.material, m.spec.wall, m.spec.r_out) * P_ATM * m.A0


def test_accepted_state_is_converged_to_the_strict_tolerance(solved):
    """Chord steps and the intermediate tolerance never leave the final state unconverged:
    a fresh Newton iteration from it moves it by less than du_tol."""
    m, levels = solved
    chord = m.options.chord
    m.options.chord = False
    try:
        n0 = len(m.newton_log)
        its = m._newton(_gas(m, levels))
    finally:
        m.options.chord = chord
    assert its == 1
    row = m.newton_log[n0]
    assert not row["chord"] and row["du"] <= m.options.du_tol and row["dp"] <= m.options.dp_tol


def test_merged_contact_pattern_sums_like_scipy(solved):
    m, _ = solved
    ai, aj, av = m.A.getValuesCSR()
    n = m.A.getSize()[0]
    rng = np.random.default_rng(7)
    rows = rng.integers(0, n, 300)
    cols = rng.integers(0, n, 300)
    rows[:50], cols[:50] = rows[50:100], cols[50:100]         # duplicates to be summed
    vals = rng.normal(size=300)
    m_saved = (list(m._xpat) if m._xpat is not None else None), m._xpat_k
    try:
        si, sj, sv = m._with_extra(ai, aj, av, (rows, cols, vals))
        si2, sj2, sv2 = m._with_extra(ai, aj, av, (rows[:10], cols[:10], vals[:10]))
    finally:
        m._xpat, m._xpat_k = m_saved
    ref = (sp.csr_matrix((av, aj, ai), shape=(n, n))
           + sp.coo_matrix((vals, (rows, cols)), shape=(n, n)).tocsr())
    got = sp.csr_matrix((sv, sj, si), shape=(n, n))
    assert abs(got - ref).max() < 1e-14
    assert np.all(np.diff(sj[si[0]:si[1]]) > 0)              # sorted, no duplicate columns
    # a subset of the positions seen: the same pattern (the matrix can be reused)
    assert np.array_equal(si2, si) and np.array_equal(sj2, sj)


def test_reused_factorisation_gives_the_fresh_newton_increment(solved):
    """The bordered matrix refilled in place (symbolic analysis kept) and a new matrix and
    solver built from the same entries give the same increment."""
    m, _ = solved
    Kb = m._kb[0]
    b = Kb.createVecRight()
    b.setArray(np.random.default_rng(11).normal(size=b.getLocalSize()))
    x1, x2 = Kb.createVecLeft(), Kb.createVecLeft()
    ai, aj, av = Kb.getValuesCSR()
    Kb.zeroEntries()
    Kb.setValuesCSR(ai, aj, av)            # as _bordered does on an unchanged pattern
    Kb.assemble()
    m.ksp.setOperators(Kb)
    m.ksp.solve(b, x1)
    fresh = PETSc.Mat().createAIJ(size=Kb.getSizes(), csr=(ai, aj, av), comm=m.comm)
    fresh.assemble()
    ksp = PETSc.KSP().create(m.comm)
    ksp.setType("preonly")
    ksp.getPC().setType("lu")
    ksp.getPC().setFactorSolverType("mumps")
    ksp.setOperators(fresh)
    ksp.solve(b, x2)
    d = (x1 - x2).norm(PETSc.NormType.NORM_INFINITY) / x2.norm(PETSc.NormType.NORM_INFINITY)
    assert d < 1e-10
    ksp.destroy()
    fresh.destroy()
