"""Eq. (1) sensor model: the sigma integrals, the rest state, the compression modes."""
import numpy as np
import pytest
from scipy.integrate import trapezoid

from spring_model import layout as L
from spring_model.network import build_network, lattice_positions
from spring_model.params import default_params, radius_of_level
from spring_model.sensors import SIGMA, sensor_readings


def test_sigma_integrals():
    # linear weight 1 - d/3 along the membrane, averaged over each edge
    for d, expect in enumerate([5 / 6, 1 / 2, 1 / 6]):
        t = np.linspace(d, d + 1, 100001)
        assert trapezoid(1 - t / 3, t) == pytest.approx(expect, rel=1e-9)
        assert SIGMA["linear"][d] == pytest.approx(expect)
    assert list(SIGMA["unweighted"]) == [1, 1, 1]
    assert list(SIGMA["local"]) == [1, 0, 0]


@pytest.mark.parametrize("weighting", ["linear", "unweighted", "local"])
@pytest.mark.parametrize("compression", ["vector", "magnitude"])
def test_sensors_zero_at_rest(weighting, compression):
    s = 0.4
    p = default_params()
    r = float(radius_of_level(s, p.module))
    p = p.replace(module={"membrane_rest_length": r},
                  sensor={"weighting": weighting, "compression": compression})
    net = build_network(L.hex7(), sleeve=True, sleeve_radius=r)
    x = lattice_positions(net, r)       # hexagon side = radius: every spring at rest
    rd = sensor_readings(x, net, np.full(7, s), p)
    assert np.abs(rd.output).max() < 1e-12
    assert np.abs(rd.membrane_strain).max() < 1e-12


def test_stretch_term_of_a_uniformly_stretched_module():
    # Regular hexagon of radius R, membrane rest l0: every edge extension R - l0, the two
    # edge directions 120 deg apart, so |stretch| = k_m (R - l0) sum(sigma) |u + v| with
    # |u + v| = 1. No neighbour: the compression term is zero.
    p = default_params()
    net = build_network(L.single())
    R = 40.0
    x = lattice_positions(net, R)
    for w, total in [("linear", 1.5), ("unweighted", 3.0), ("local", 1.0)]:
        rd = sensor_readings(x, net, [0.5], p.replace(sensor={"weighting": w}))
        expect = p.module.k_membrane * (R - p.module.membrane_rest_length) * total
        assert np.allclose(rd.output, expect, rtol=1e-12)
        assert np.allclose(rd.membrane_strain, R / p.module.membrane_rest_length - 1)


def test_vector_mode_cancels_equal_squeezes_and_magnitude_adds_them():
    p = default_params().replace(sensor={"A": 1.0, "compression": "vector"})
    lay = L.sheet(2, 1)
    net = build_network(lay)
    R = 30.0
    x = lattice_positions(net, R)
    s = np.array([0.5, 0.5])                    # r = 38.5 > R: both internal springs squeezed
    ki = p.module.k_internal_min + 0.5 * (p.module.k_internal_max - p.module.k_internal_min)
    squeeze = ki * (float(radius_of_level(0.5, p.module)) - R)
    vec = sensor_readings(x, net, s, p)
    mag = sensor_readings(x, net, s, p.replace(sensor={"compression": "magnitude"}))
    # module 0 sensor 0 touches module 1 sensor 3
    assert vec.compression_magnitude[0, 0] == pytest.approx(0.0, abs=1e-12)
    assert mag.compression_magnitude[0, 0] == pytest.approx(2 * squeeze, rel=1e-12)
    assert mag.compression_magnitude[0, 1] == 0.0            # free sensor
    assert np.allclose(vec.module_strain, vec.output.mean(axis=1))


@pytest.mark.parametrize("mode", ["vector", "magnitude", "squeeze"])
def test_sensor_output_equals_sensor_readings(mode):
    """The loops' shortcut (only the reading's own terms) gives Eq. (1) bit for bit."""
    from spring_model.layout import hex7
    from spring_model.network import network_for
    from spring_model.sensors import sensor_output
    from spring_model.equilibrium import solve_equilibrium
    p = default_params().replace(sensor={"compression": mode})
    lv = np.array([0.5, 1.0, 0.3, 0.5, 0.5, 0.5, 0.2])
    net = network_for(hex7(), p, lv, sleeve=True)
    x = solve_equilibrium(net, lv, p).x
    assert np.array_equal(sensor_output(x, net, lv, p), sensor_readings(x, net, lv, p).output)


def _regular_hexagons():
    """Two CCW regular hexagons, node j at 60 deg x j (radius 1, centre 0; radius 3, centre
    (10, 5)), and Eq. (1)'s unit vectors there: u_j to node j+1 at 60 j + 120 deg, v_j to node
    j-1 at 60 j - 120 deg (a hexagon's chord is perpendicular to its mid radius)."""
    a = np.radians(60.0 * np.arange(6))
    ring = np.stack([np.cos(a), np.sin(a)], axis=-1)
    P = np.stack([ring, np.array([10.0, 5.0]) + 3.0 * ring])
    u = np.stack([np.cos(a + 2 * np.pi / 3), np.sin(a + 2 * np.pi / 3)], axis=-1)
    v = np.stack([np.cos(a - 2 * np.pi / 3), np.sin(a - 2 * np.pi / 3)], axis=-1)
    return P, u, v


def test_stretch_term_sums_the_ccw_and_cw_halves_edge_by_edge():
    """Eq. (1)'s stretch vector at node j: sum_d sigma_d T_(j+d) u_j + sum_d sigma_d T_(j-1-d)
    v_j, edge e from node e to e+1. With T_e = 10^e every edge has its own decimal digit, so
    6 x (CCW, CW sums) under sigma = (5, 3, 1) / 6 read off by hand:
    node 0: CCW 5 T0 + 3 T1 + T2 = 135, CW 5 T5 + 3 T4 + T3 = 531000; and so on."""
    from spring_model.sensors import stretch_term
    P, u, v = _regular_hexagons()
    T = 10.0 ** np.arange(6)
    ccw6 = np.array([135, 1350, 13500, 135000, 350001, 500013], dtype=float)
    cw6 = np.array([531000, 310005, 100053, 531, 5310, 53100], dtype=float)
    expect = (ccw6[:, None] * u + cw6[:, None] * v) / 6
    # module 1 (another radius and centre, the same u, v): T_e = 10^(e-2), sums rolled by 2
    T2 = np.stack([T, np.roll(T, 2)])
    expect2 = np.stack([expect, (np.roll(ccw6, 2)[:, None] * u
                                 + np.roll(cw6, 2)[:, None] * v) / 6])
    np.testing.assert_allclose(stretch_term(T2, P, "linear"), expect2, rtol=1e-13, atol=1e-9)
    # local: CCW = T_j, CW = T_(j-1); unweighted: CCW = T_j + T_(j+1) + T_(j+2), ...
    np.testing.assert_allclose(stretch_term(T[None], P[:1], "local")[0],
                               T[:, None] * u + np.roll(T, 1)[:, None] * v, rtol=1e-13)
    ccw1 = np.array([111, 1110, 11100, 111000, 110001, 100011], dtype=float)
    cw1 = np.array([111000, 110001, 100011, 111, 1110, 11100], dtype=float)
    np.testing.assert_allclose(stretch_term(T[None], P[:1], "unweighted")[0],
                               ccw1[:, None] * u + cw1[:, None] * v, rtol=1e-13)
