"""Single module against closed forms: Lame, an independent finite-strain ODE, the gas law,
and the frozen level -> gas mapping (free radius r*(s))."""
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from fem_reference.gas import gas_amount
from fem_reference.material import P_ATM, Material
from fem_reference.run import build_model, run_configuration

H = 1.0


def _outer_strain(model):
    from fem_reference.results import sensor_values
    return float(np.mean(sensor_values(model)["surface_strain"][0]))


@pytest.mark.parametrize("mu, nu, lam", [
    (0.03, 0.45, 0.27),     # the defaults: 2 x 0.03 x 0.45 / 0.1 MPa
    (1.0, 0.25, 1.0),       # nu = 1/4: lam = mu
    (1.0, 0.3, 1.5),        # E = 2.6: 2.6 x 0.3 / (1.3 x 0.4)
    (0.5, 0.4, 2.0),        # E = 1.4: 1.4 x 0.4 / (1.4 x 0.2)
])
def test_lame_first_parameter_by_hand(mu, nu, lam):
    """lam = E nu / ((1 + nu)(1 - 2 nu)) with E = 2 mu (1 + nu), the 3D value that plane
    strain keeps (hand numbers, not the material's own attributes)."""
    assert Material(mu=mu, nu=nu).lam == pytest.approx(lam, rel=1e-12)


def test_lame_thick_ring_small_strain():
    m = Material(k_f=0.0)      # isotropic matrix: Lame applies
    model = build_model("single", h=H, material=m)
    model.solve([0.0005])
    p = model.p[0]
    a, b = model.spec.r_in, model.spec.r_out
    E = 2 * m.mu * (1 + m.nu)
    lame = 2 * p * a ** 2 * (1 - m.nu ** 2) / (E * (b ** 2 - a ** 2))   # u(b) / b, plane strain
    fem = _outer_strain(model)
    err = abs(fem - lame) / lame
    print(f"Lame: p = {p:.4g} MPa, u_b/b FEM {fem:.6g} vs Lame {lame:.6g}, rel. error {err:.2e}")
    assert 1e-5 < lame < 1e-3
    assert err < 1e-3


def _ode_outer_radius(p, a, b, m: Material):
    """Independent solution: shoot on r(a) for the state (r, S = R P_r) with
    S' = P_t, r' = lr solving P_r(lr, r/R) = S/R; P_r(a) = -p r(a)/a, target P_r(b) = 0."""
    lam = m.lam

    def Pr(lr, lt):
        return m.mu * (lr - 1 / lr) + lam * math.log(lr * lt) / lr

    def Pt(lr, lt):
        e = max(lt - 1, 0.0)
        return m.mu * (lt - 1 / lt) + lam * math.log(lr * lt) / lt + m.k_f * (e + m.beta * e * e)

    def lr_of(S_over_R, lt):
        return brentq(lambda l: Pr(l, lt) - S_over_R, 0.05, 5.0, xtol=1e-14)

    def rhs(R, y):
        r, S = y
        lt = r / R
        lr = lr_of(S / R, lt)
        return [lr, Pt(lr, lt)]

    def miss(ra):
        sol = solve_ivp(rhs, (a, b), [ra, -p * ra / a * a], rtol=1e-11, atol=1e-12)
        return sol.y[1, -1], sol.y[0, -1]

    ra = brentq(lambda ra: miss(ra)[0], a * 1.0001, a * 3, xtol=1e-12)
    return miss(ra)[1], ra


def test_finite_strain_ring_against_ode():
    model = build_model("single", h=H)
    model.solve([1.0])
    p = model.p[0]
    a, b = model.spec.r_in, model.spec.r_out
    rb, ra = _ode_outer_radius(p, a, b, model.material)
    fem_rb = b * (1 + _outer_strain(model))
    fem_ra = math.sqrt(model.areas()[0] / math.pi)
    err_b = abs(fem_rb - rb) / (rb - b)
    err_a = abs(fem_ra - ra) / (ra - a)
    print(f"ODE at p = {p:.5g} MPa: r(b) FEM {fem_rb:.5f} vs ODE {rb:.5f} (rel. error of the "
          f"displacement {err_b:.2e}); r(a) {fem_ra:.5f} vs {ra:.5f} ({err_a:.2e}); "
          f"hoop stretch {rb / b:.3f}")
    assert rb / b > 1.7
    assert err_b < 2e-3 and err_a < 2e-3


def test_gas_law_closes_the_pressure():
    rec, model = run_configuration("single", [0.6], h=H)
    A, A0 = model.areas()[0], model.A0[0]
    n = float(gas_amount(0.6))
    assert (model.p[0] + P_ATM) * A == pytest.approx(n * P_ATM * A0, rel=1e-12)
    # the area the gas law uses is the deformed cavity: compare with the polygon of the
    # deformed P2 cavity nodes (independent of the boundary-integral formula)
    from dolfinx import fem
    V = model.V
    fac = model.ft.indices[model.ft.values == 1100]
    d = fem.locate_dofs_topological(V, 1, fac.astype(np.int32))
    X = V.tabulate_dof_coordinates()[d, :2]
    x = X + model.u.x.array.reshape(-1, 2)[d]
    o = np.argsort(np.arctan2(X[:, 1], X[:, 0]))
    xs, ys = x[o, 0], x[o, 1]
    poly = 0.5 * abs(np.dot(xs, np.roll(ys, -1)) - np.dot(ys, np.roll(xs, -1)))
    assert A == pytest.approx(poly, rel=2e-4)
    assert rec["modules"][0]["pressure"] == pytest.approx(n * P_ATM * A0 / poly - P_ATM, rel=5e-3)


@pytest.mark.parametrize("s", [0.0, 0.3, 1.0])
def test_free_module_reaches_the_hardware_radius(s):
    """The level is the hardware's outer radius r(s) = 27 + 23 s mm (paper Sec. III), not a
    spring-model output: 27.0 / 33.9 / 50.0 mm."""
    rec, _ = run_configuration("single", [s], h=H)
    r = rec["modules"][0]["radius"]
    rs = 27.0 + 23.0 * s
    print(f"level {s}: FEM radius {r:.4f} mm, hardware r(s) {rs:.4f} mm")
    assert r == pytest.approx(rs, rel=5e-4)
    assert rec["max_overlap"] == 0.0


def test_gas_follows_a_changed_material_and_the_radius_stays():
    """A stiffer wall needs more gas for the same radius (the radius is the fact)."""
    from fem_reference.material import Material
    stiff = Material(mu=0.06)
    assert float(gas_amount(0.7, stiff)) > float(gas_amount(0.7)) * 1.01   # +1.8 %
    rec, _ = run_configuration("single", [0.7], h=H, material=stiff)
    assert rec["modules"][0]["radius"] == pytest.approx(27.0 + 23.0 * 0.7, rel=5e-4)
