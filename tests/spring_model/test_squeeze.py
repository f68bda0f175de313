"""The normal squeeze q and the "squeeze" reading of Eq. (1)'s compression term.

Expected values are derived by hand (regular hexagons placed by hand, not solved) or
recomputed in the test from node positions with explicit loops.
"""
import math

import numpy as np
import pytest

from spring_model import load_params, parse_layout, solve_equilibrium
from spring_model.network import SLEEVE, build_network, network_for
from spring_model.params import k_internal_of_level, radius_of_level
from spring_model.physics import spring_constants, spring_forces
from spring_model.sensors import normal_squeeze, outward_normals, sensor_readings


def _hexagons(net, centres, a):
    """Positions: regular hexagons of circumradius a [mm] (side a) around the centres."""
    x = np.zeros((net.n_nodes, 2))
    for m, c in enumerate(centres):
        x[net.centre[m]] = c
        for j in range(6):
            t = math.radians(60 * j)
            x[net.perimeter[m, j]] = c + a * np.array([math.cos(t), math.sin(t)])
    return x


def _squeeze_params(A=1.3):
    return load_params(None).replace(sensor={"compression": "squeeze", "A": A})


def test_two_unequal_hexagons_closed_form():
    """Module 0 at the origin, module 1 at (2a, 0), sharing node (a, 0). At module 0's sensor 0
    the neighbour's internal spring (tension k_i1 (a - r1), towards c1 = +x) and its two
    membrane edges (tension k_m (a - l0), towards (a, 0) + a (1/2, +-sqrt(3)/2)) give
    F_o . x = k_i1 (a - r1) + k_m (a - l0); n = +x, so q0 = k_i1 (r1 - a) - k_m (a - l0)."""
    params = _squeeze_params()
    mp = params.module
    net = build_network(parse_layout("sheet:2x1"))
    a = 36.0
    s = np.array([0.2, 0.9])
    x = _hexagons(net, [np.zeros(2), np.array([2 * a, 0.0])], a)
    k_i, r = k_internal_of_level(s, mp), radius_of_level(s, mp)
    km, l0 = mp.k_membrane, mp.membrane_rest_length
    q0 = k_i[1] * (r[1] - a) - km * (a - l0)       # module 0, sensor 0 (squeezed by 1)
    q1 = k_i[0] * (r[0] - a) - km * (a - l0)       # module 1, sensor 3 (pulled by 0)
    assert q0 > 0 > q1                              # the state is asymmetric on purpose
    f = spring_forces(x, net, spring_constants(net, s, params))
    q = normal_squeeze(x, net, f)
    assert q[0, 0] == pytest.approx(q0, rel=1e-12)
    assert q[1, 3] == pytest.approx(q1, rel=1e-12)
    free = np.ones((2, 6), bool)
    free[0, 0] = free[1, 3] = False
    rd = sensor_readings(x, net, s, params)
    assert np.all(rd.squeeze[free] == 0)
    assert rd.squeeze[0, 0] == pytest.approx(q0, rel=1e-12)
    # Eq. (1) in squeeze mode: |stretch| + A max(q, 0)
    st = np.linalg.norm(rd.stretch, axis=-1)
    assert rd.output[0, 0] == pytest.approx(st[0, 0] + 1.3 * q0, rel=1e-12)
    assert rd.output[1, 3] == pytest.approx(st[1, 3], rel=1e-12)     # pulled: no squeeze
    assert np.allclose(rd.output[free], st[free])


def test_outward_normals_of_a_regular_and_a_dented_hexagon():
    t = np.radians(60 * np.arange(6))
    P = np.stack([np.cos(t), np.sin(t)], axis=-1)[None] * 30.0
    assert np.allclose(outward_normals(P)[0], P[0] / 30.0)
    D = P.copy()
    D[0, 0] = [10.0, 0.0]               # node 0 pushed in past its neighbours: a reflex node
    n = outward_normals(D)[0, 0]
    assert n[0] > 0.99                  # still points out of the module (+x)


def test_link_mode_magnet_spring():
    """Link mode: the magnet spring (rest 0) between module 0's sensor 0 at (a, 0) and module
    1's sensor 3 at (a + g, 0) pulls module 0's node outwards by k_link g: q0 = -k_link g."""
    params = _squeeze_params().replace(attachment={"mode": "link"})
    net = build_network(parse_layout("sheet:2x1"), attachment="link")
    a, g = 33.0, 0.4
    x = _hexagons(net, [np.zeros(2), np.array([2 * a + g, 0.0])], a)
    s = np.array([0.5, 0.5])
    q = normal_squeeze(x, net, spring_forces(x, net, spring_constants(net, s, params)))
    k = params.attachment.k_link
    assert q[0, 0] == pytest.approx(-k * g, rel=1e-12)
    assert q[1, 3] == pytest.approx(-k * g, rel=1e-12)
    x[net.perimeter[1, 3]] = [a - g, 0.0]      # overlapping: the link pushes them apart
    q = normal_squeeze(x, net, spring_forces(x, net, spring_constants(net, s, params)))
    assert q[0, 0] == pytest.approx(k * g, rel=1e-12)


def test_sleeve_squeeze_recomputed_from_positions():
    """Sleeved hex7 solved with module 1 at 1.0: at every sleeve node, q recomputed here from
    the node positions alone (sleeve tensions k_s (l - l_rest), the normal from the module's
    two membrane edges) equals the library's."""
    params = _squeeze_params()
    lay = parse_layout("hex7")
    s0 = np.full(7, 0.5)
    net = network_for(lay, params, s0, sleeve=True)
    s = s0.copy()
    s[1] = 1.0
    res = solve_equilibrium(net, s, params)
    x = res.x
    rd = sensor_readings(x, net, s, params)
    ks = params.sleeve.stiffness
    sl = np.flatnonzero(net.kind == SLEEVE)
    checked = 0
    for m in range(7):
        for j in range(6):
            v = net.perimeter[m, j]
            if not net.on_sleeve[m, j]:
                continue
            F = np.zeros(2)
            for e in sl:
                a, b = net.springs[e]
                if v not in (a, b):
                    continue
                o = b if v == a else a
                d = x[o] - x[v]
                L = math.hypot(*d)
                F += ks * (L - net.rest_fixed[e]) * d / L
            p_prev = x[net.perimeter[m, (j - 1) % 6]]
            p_next = x[net.perimeter[m, (j + 1) % 6]]
            t1 = (x[v] - p_prev) / np.linalg.norm(x[v] - p_prev)
            t2 = (p_next - x[v]) / np.linalg.norm(p_next - x[v])
            n = np.array([t1[1] + t2[1], -(t1[0] + t2[0])])
            n /= np.linalg.norm(n)
            assert rd.squeeze[m, j] == pytest.approx(-F @ n, rel=1e-9, abs=1e-12)
            checked += 1
    assert checked >= 6
    assert np.all(rd.squeeze[1][net.on_sleeve[1]] > 1.0)    # the inflated module presses out


def test_contact_squeeze_is_mutual_at_a_mirror_symmetric_equilibrium():
    """hex7 with module 1 (on the +x axis) at 0.9, the rest at 0.3, in equilibrium: mirror
    symmetry about the x axis makes both outward normals at the node modules 0 and 1 share
    +-x, so by Newton's third law both feel the same squeeze there; and the inflated module
    does squeeze the centre one."""
    params = _squeeze_params().replace(solver={"gtol": 1e-10})
    lay = parse_layout("hex7")
    s = np.full(7, 0.3)
    s[1] = 0.9
    net = network_for(lay, params, np.full(7, 0.3))
    res = solve_equilibrium(net, s, params)
    q = sensor_readings(res.x, net, s, params).squeeze
    assert q[0, 0] == pytest.approx(q[1, 3], rel=1e-6)
    assert q[0, 0] > 0.1
    assert q[0, 0] > q[0, 1] and q[0, 0] > q[0, 3]
