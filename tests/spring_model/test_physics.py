"""Energy, gradient, Hessian and TRF Jacobian: finite differences and invariants."""
import numpy as np
import pytest

from spring_model import layout as L
from spring_model import physics as P
from spring_model.network import build_network, lattice_positions
from spring_model.params import default_params
from spring_model.sensors import sensor_readings

PARAMS = default_params()


def _perturbed(net, seed, r=35.0, amp=2.0):
    rng = np.random.default_rng(seed)
    return lattice_positions(net, r) + amp * rng.standard_normal((net.n_nodes, 2))


@pytest.mark.parametrize("attachment", ["shared", "link"])
def test_gradient_and_hessian_match_finite_differences(attachment):
    lay = L.sheet(3, 2)
    net = build_network(lay, attachment=attachment, sleeve=True, sleeve_radius=33.0)
    levels = np.random.default_rng(1).uniform(0, 1, lay.n_modules)
    sc = P.spring_constants(net, levels, PARAMS, boundary_active=True)
    x = _perturbed(net, 2)
    g = P.gradient(x, net, sc).reshape(-1)
    h = 1e-6
    fd = np.zeros_like(g)
    for i in range(len(g)):
        xp, xm = x.reshape(-1).copy(), x.reshape(-1).copy()
        xp[i] += h
        xm[i] -= h
        fd[i] = (P.energy(xp.reshape(-1, 2), net, sc) - P.energy(xm.reshape(-1, 2), net, sc)) / (2 * h)
    assert np.abs(g - fd).max() < 1e-5 * (1 + np.abs(g).max())

    pat = P.hessian_pattern(net)
    H = P.hessian(x, net, sc, pat).toarray()
    free = pat.free
    fdH = np.zeros((len(free), len(free)))
    for c, i in enumerate(free):
        xp, xm = x.reshape(-1).copy(), x.reshape(-1).copy()
        xp[i] += h
        xm[i] -= h
        gp = P.gradient(xp.reshape(-1, 2), net, sc).reshape(-1)[free]
        gm = P.gradient(xm.reshape(-1, 2), net, sc).reshape(-1)[free]
        fdH[:, c] = (gp - gm) / (2 * h)
    assert np.abs(H - fdH).max() < 1e-5 * np.abs(H).max()
    assert np.abs(H - H.T).max() < 1e-12 * np.abs(H).max()
    E, g2, H2, _, gfull = P.evaluate(x, net, sc, pat)
    assert np.allclose(gfull, g, rtol=1e-13, atol=1e-12)
    assert E == pytest.approx(P.energy(x, net, sc), rel=1e-14)
    assert np.allclose(g2, g[free], rtol=1e-13, atol=1e-12)
    assert np.allclose(H2.toarray(), H, rtol=1e-13, atol=1e-12)


def test_psd_model_hessian_is_positive_semidefinite():
    lay = L.hex7()
    net = build_network(lay)
    sc = P.spring_constants(net, np.full(7, 1.0), PARAMS)
    x = lattice_positions(net, 30.0)        # internal springs strongly compressed
    pat = P.hessian_pattern(net)
    assert np.linalg.eigvalsh(P.hessian(x, net, sc, pat).toarray()).min() < 0
    assert np.linalg.eigvalsh(P.hessian(x, net, sc, pat, psd=True).toarray()).min() > -1e-10


def test_residual_jacobian_matches_finite_differences():
    net = build_network(L.hex7(), attachment="link")
    sc = P.spring_constants(net, np.linspace(0, 1, 7), PARAMS)
    x = _perturbed(net, 3)
    r = P.residuals(x, net, sc)
    assert 0.5 * r @ r == pytest.approx(P.energy(x, net, sc), rel=1e-12)
    J = P.residual_jacobian(x, net, sc).toarray()
    h = 1e-6
    for i in range(2 * net.n_nodes):
        xp, xm = x.reshape(-1).copy(), x.reshape(-1).copy()
        xp[i] += h
        xm[i] -= h
        col = (P.residuals(xp.reshape(-1, 2), net, sc) - P.residuals(xm.reshape(-1, 2), net, sc)) / (2 * h)
        assert np.abs(J[:, i] - col).max() < 1e-6


def test_energy_and_sensors_invariant_to_rigid_motion():
    lay = L.hex7()
    net = build_network(lay, sleeve=True, sleeve_radius=34.0)
    levels = np.random.default_rng(4).uniform(0, 1, 7)
    sc = P.spring_constants(net, levels, PARAMS)
    x = _perturbed(net, 5, amp=1.0)
    th = 0.7
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    y = x @ R.T + np.array([123.0, -45.0])
    assert P.energy(y, net, sc) == pytest.approx(P.energy(x, net, sc), rel=1e-12)
    for mode in ("vector", "magnitude"):
        p = PARAMS.replace(sensor={"compression": mode})
        a = sensor_readings(x, net, levels, p).output
        b = sensor_readings(y, net, levels, p).output
        assert np.allclose(a, b, rtol=1e-10, atol=1e-12)
    # the gradient rotates with the body and sums to zero force and zero torque
    g = P.gradient(x, net, sc)
    assert np.allclose(P.gradient(y, net, sc), g @ R.T, atol=1e-9)
    assert np.abs(g.sum(axis=0)).max() < 1e-9
    c = x - x.mean(axis=0)
    assert abs(np.sum(c[:, 0] * g[:, 1] - c[:, 1] * g[:, 0])) < 1e-8


@pytest.mark.parametrize("gas", [False, True])
def test_hessian_pattern_equals_a_plain_coo_assembly(gas):
    """The block-level pattern (structure and scatter maps) against the textbook assembly:
    every spring's 16 entries (and the per-module term's 196 over its 7 nodes) summed by scipy's COO,
    rows and columns of the fixed dofs dropped; a random free set with unequal gaps."""
    lay = L.sheet(4, 3)
    net = build_network(lay, attachment="shared", sleeve=True, sleeve_radius=33.0)
    rng = np.random.default_rng(7)
    free = np.sort(rng.choice(2 * net.n_nodes, 2 * net.n_nodes - 5, replace=False))
    pat = P.hessian_pattern(net, free, modules=gas)
    S = net.n_springs
    blocks = rng.standard_normal(3 * S)
    a, b = net.springs[:, 0], net.springs[:, 1]
    rows, cols, vals = [], [], []
    for (i, j, sg) in [(a, a, 1.0), (a, b, -1.0), (b, a, -1.0), (b, b, 1.0)]:
        for u, v, c in [(0, 0, 0), (0, 1, 1), (1, 0, 1), (1, 1, 2)]:
            rows.append(2 * i + u)
            cols.append(2 * j + v)
            vals.append(sg * blocks[c * S:(c + 1) * S])
    nf = 2 * net.n_nodes
    if gas:
        M = len(net.perimeter)
        gb = rng.standard_normal((M, 14, 14))
        gb = gb + gb.transpose(0, 2, 1)          # symmetric, as every Hessian block
        nodes7 = np.concatenate([net.perimeter, net.centre[:, None]], axis=1)
        d = (2 * nodes7[:, :, None] + np.arange(2)).reshape(M, 14)   # (m, 2 j + u)
        rows.append(np.repeat(d, 14, axis=1).ravel())
        cols.append(np.tile(d, (1, 14)).ravel())
        vals.append(gb.ravel())
    import scipy.sparse as sp
    ref = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                        shape=(nf, nf)).tocsc()[free][:, free]
    H = P.assemble_blocks(pat, blocks)
    if gas:
        H.data = H.data + pat.module_scatter @ gb.ravel()
    assert H.shape == ref.shape
    assert np.abs((H - ref).toarray()).max() < 1e-12
    # the structure: exactly the entries some spring (or module) couples, sorted per row
    ones = sp.coo_matrix((np.ones(sum(len(r) for r in rows)),
                          (np.concatenate(rows), np.concatenate(cols))),
                         shape=(nf, nf)).tocsc()[free][:, free]
    ones.sort_indices()
    assert np.array_equal(pat.indptr, ones.indptr)
    assert np.array_equal(pat.indices, ones.indices)
