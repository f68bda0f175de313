"""The gas term: sealed air per module, isothermal on the shoelace area of
its perimeter nodes. Closed forms, finite differences, invariants, an independent minimiser,
and what it does to a squeezed module."""
import warnings

import numpy as np
import pytest
from scipy.optimize import minimize

from spring_model import physics as P
from tests.spring_model.fd import central_differences
from spring_model.errors import InputError
from spring_model.layout import hex7, single
from spring_model.loadcell import loadcell_spring
from spring_model.network import build_network, lattice_positions, network_for
from spring_model.params import default_params, default_params_text, free_radius, load_params
from spring_model.equilibrium import lattice_guess, solve_equilibrium

GAS = default_params().replace(gas={"fraction": 0.6})
LV = np.array([0.5, 1.0, 0.3, 0.5, 0.5, 0.5, 0.2])


def test_defaults_have_no_gas_and_bad_values_are_refused(tmp_path):
    assert default_params().gas.fraction == 0.0
    assert P.spring_constants(build_network(hex7()), np.full(7, 0.5), default_params()).gas is None
    f = tmp_path / "p.toml"
    f.write_text(default_params_text().replace("fraction = 0.0", "fraction = -0.1"))
    with pytest.raises(InputError, match=r"\[gas\] fraction = -0.1"):
        load_params(f)


def test_uniformly_scaled_free_module_closed_form():
    """Free hexagon scaled by lam: A = lam^2 A_ref, E = c (lam^2 - 1 - 2 ln lam) with
    c = fraction p depth A_ref and A_ref = 3 sqrt(3) / 2 r*(s)^2; invariant under rigid
    motions."""
    net = build_network(single())
    s = 0.7
    sc = P.spring_constants(net, [s], GAS)
    r = float(free_radius(s, GAS.module))
    a_ref = 1.5 * np.sqrt(3) * r * r
    g = GAS.gas
    c = g.fraction * g.pressure * g.depth * a_ref
    assert sc.gas.A_ref[0] == pytest.approx(a_ref, rel=1e-14)
    assert sc.gas.c[0] == pytest.approx(c, rel=1e-14)
    x0 = lattice_positions(net, r)
    for lam in (0.8, 1.0, 1.1):
        x = x0 * lam
        assert P.gas_areas(x, sc.gas)[0] == pytest.approx(lam ** 2 * a_ref, rel=1e-12)
        assert P.gas_energy(x, sc.gas) == pytest.approx(c * (lam ** 2 - 1 - 2 * np.log(lam)),
                                                        rel=1e-10, abs=1e-12)
        th = 0.7
        R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        assert P.gas_energy(x @ R.T + [3.0, -5.0], sc.gas) == pytest.approx(
            P.gas_energy(x, sc.gas), rel=1e-12, abs=1e-12)
    # at the free state the gas exerts no force: a free module keeps r*(s)
    assert np.abs(P.gas_gradient(x0, sc.gas, net.n_nodes)).max() < 1e-12
    res = solve_equilibrium(net, [s], GAS)
    rr = np.linalg.norm(res.x[net.perimeter[0]] - res.x[net.centre[0]], axis=1)
    assert rr == pytest.approx(np.full(6, r), abs=1e-6)


def test_gradient_and_hessian_match_finite_differences():
    net = network_for(hex7(), GAS, LV, sleeve=True)
    sc = P.spring_constants(net, LV, GAS)
    x = lattice_guess(net, LV, GAS) + np.random.default_rng(0).normal(scale=0.5,
                                                                      size=(net.n_nodes, 2))
    g = P.gradient(x, net, sc).reshape(-1)
    pat = P.hessian_pattern(net, modules=True)
    H = P.hessian(x, net, sc, pat).toarray()
    free = pat.free
    fd_g, fd_H = central_differences(x, net, sc, free)
    assert np.abs(g - fd_g).max() < 1e-7 * np.abs(g).max()
    assert np.abs(H - fd_H).max() < 1e-6 * np.abs(H).max()
    assert np.abs(H - H.T).max() < 1e-12 * np.abs(H).max()
    # the gas blocks really are in: without them the Hessian differs
    nogas = P.hessian(x, net, P.SpringConstants(sc.k, sc.l0), pat).toarray()
    assert np.abs(H - nogas).max() > 0.1 * np.abs(H).max()
    st = P.evaluate_state(x, net, sc, pat)
    assert st.E == pytest.approx(P.energy(x, net, sc), rel=1e-14)
    assert np.allclose(st.H.toarray(), H, rtol=1e-13, atol=1e-12)
    with pytest.raises(ValueError, match="modules=True"):
        P.hessian(x, net, sc, P.hessian_pattern(net))
    # the PSD model keeps the rank-one term only
    Hp = P.hessian(x, net, sc, pat, psd=True).toarray()
    assert np.linalg.eigvalsh(Hp - P.hessian(x, net, P.SpringConstants(sc.k, sc.l0), pat,
                                             psd=True).toarray()).min() > -1e-9


def test_fast_solver_agrees_with_an_independent_minimiser():
    """The fast solver (certified Newton) and scipy's BFGS on the same energy, public gauge."""
    net = network_for(hex7(), GAS, LV, sleeve=True)
    p = GAS.replace(solver={"gtol": 1e-9})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        r = solve_equilibrium(net, LV, p)
    sc = P.spring_constants(net, LV, p)
    free = P.free_dofs(net)
    base = r.x.reshape(-1).copy()
    x0 = lattice_guess(net, LV, p).reshape(-1)

    def fun(z):
        y = base.copy()
        y[free] = z
        return P.energy(y.reshape(-1, 2), net, sc), P.gradient(y.reshape(-1, 2), net, sc).reshape(-1)[free]
    res = minimize(fun, x0[free], jac=True, method="BFGS", options={"gtol": 1e-8, "maxiter": 20000})
    assert np.abs(res.x - r.x.reshape(-1)[free]).max() < 1e-4
    # and the gas moved the answer: without gas the equilibrium differs by far more
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        r0 = solve_equilibrium(net, LV, p.replace(gas={"fraction": 0.0}))
    assert np.abs(r0.x - r.x).max() > 0.1


def test_gas_holds_area_and_stiffens_the_squeeze():
    """More gas: squeezed modules keep more of their free area, and the load cell's k(s)
    rises (the air resists the area change the plates impose)."""
    net = network_for(hex7(), GAS, LV, sleeve=True)
    dev = []
    for frac in (0.0, 0.3, 1.0):
        p = GAS.replace(gas={"fraction": frac})
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            r = solve_equilibrium(net, LV, p)
        sc = P.spring_constants(net, LV, GAS)
        dev.append(np.abs(P.gas_areas(r.x, sc.gas) / sc.gas.A_ref - 1).max())
    assert dev[0] > dev[1] > dev[2]
    k0 = loadcell_spring([0.5], default_params())["k_module"][0]
    k1 = loadcell_spring([0.5], GAS)["k_module"][0]
    assert k1 > 1.2 * k0


def test_trf_refuses_gas():
    net = build_network(hex7())
    with pytest.raises(InputError, match="no gas term"):
        solve_equilibrium(net, np.full(7, 0.5), GAS, solver="trf")
