"""The pneumatic module model (``[module] model = "pneumatic"``) against hand derivations:
the free module's radius and pressure, the squeeze between two plates, the Hessian against
finite differences, Newton's third law at the contacts."""
import math

import numpy as np
import pytest

from spring_model import physics as P
from tests.spring_model.fd import central_differences
from spring_model.equilibrium import solve_equilibrium
from spring_model.errors import InputError
from spring_model.layout import hex7, single
from spring_model.loadcell import module_force_curve
from spring_model.network import build_network, lattice_positions, network_for
from spring_model.params import air_amount, default_params, load_params
from spring_model.sensors import sensor_readings

PN = default_params().replace(module={"model": "pneumatic", "membrane_rest_length": 24.0},
                              sensor={"compression": "squeeze"}, solver={"gtol": 1e-9})
P_ATM, DEPTH = 0.101325, 84.0


def _free_module_by_hand(s, km, l0):
    """R = r(s); membrane tension T = k_m (R - l0); a hexagon's dA/dR = 3 sqrt(3) R, so the
    virtual work of R gives (p - p_atm) depth 3 sqrt(3) R = 6 T, p - p_atm = 2 T /
    (sqrt(3) R depth) [MPa]."""
    R = 27.0 + 23.0 * s
    T = km * (R - l0)
    return R, 2 * T / (math.sqrt(3) * R * DEPTH)


@pytest.mark.parametrize("s", [0.0, 0.3, 1.0])
def test_free_module_radius_and_pressure_from_the_force_balance(s):
    net = build_network(single())
    R, dp = _free_module_by_hand(s, 1.0, 24.0)
    # n R T = p V at the free state: (p_atm + dp) (3 sqrt(3)/2 R^2) depth
    n_hand = (P_ATM + dp) * 1.5 * math.sqrt(3) * R * R * DEPTH
    assert air_amount(s, PN.module) == pytest.approx(n_hand, rel=1e-12)
    # from a start that is not the answer (a smaller, rotated, sheared hexagon)
    rng = np.random.default_rng(3)
    x0 = lattice_positions(net, 0.8 * R) + rng.normal(scale=0.8, size=(net.n_nodes, 2))
    r = solve_equilibrium(net, [s], PN, x0=x0)
    d = r.x[net.perimeter[0]] - r.x[net.centre[0]]
    assert np.linalg.norm(d, axis=1) == pytest.approx(np.full(6, R), abs=1e-7)
    rd = sensor_readings(r.x, net, [s], PN)
    assert rd.pressure[0] == pytest.approx(1e3 * dp, rel=1e-7, abs=1e-9)   # kPa
    assert r.in_regime


def test_the_spring_model_reports_no_pressure():
    net = build_network(single())
    p = default_params()
    r = solve_equilibrium(net, [0.5], p)
    assert np.isnan(sensor_readings(r.x, net, [0.5], p).pressure).all()


def _plate_stiffness_by_hand(s, km, l0):
    """A free module squeezed between frictionless plates on its top (sensors 1, 2) and
    bottom (4, 5) edges, the top plate lowered by delta (half-gap h = h0 - delta / 2). By
    both mirror symmetries the state is nodes 0, 3 at (+-X, 0), nodes 1, 2, 4, 5 at
    (+-a, +-h): four edges of length L = sqrt(u^2 + h^2), u = X - a, two of 2 a, area
    A = 2 h (X + a). E(h, X, a) = 2 k (L - l0)^2 + k (2 a - l0)^2 + G(A) with G' = -(p -
    p_atm) depth, G'' = n / A^2; dF/ddelta = 1/4 d2E*/dh2, E* minimised over (X, a): the
    Schur complement of the 3 x 3 Hessian."""
    R, dp = _free_module_by_hand(s, km, l0)
    h, X, a = R * math.sqrt(3) / 2, R, R / 2
    u, L = X - a, R
    n = (P_ATM + dp) * 1.5 * math.sqrt(3) * R * R * DEPTH
    A = 2 * h * (X + a)
    G1, G2 = -dp * DEPTH, n / A ** 2
    uu = 4 * km * (u * u / L ** 2 + (L - l0) * h * h / L ** 3)
    hh = 4 * km * (h * h / L ** 2 + (L - l0) * u * u / L ** 3)
    uh = 4 * km * (u * h / L ** 2 - (L - l0) * u * h / L ** 3)
    dA = np.array([2 * (X + a), 2 * h, 2 * h])                 # (h, X, a)
    d2A = np.array([[0, 2, 2], [2, 0, 0], [2, 0, 0]], dtype=float)
    Hm = np.array([[hh, uh, -uh], [uh, uu, -uu], [-uh, -uu, uu + 8 * km]])
    H = Hm + G2 * np.outer(dA, dA) + G1 * d2A
    schur = H[0, 0] - H[0, 1:] @ np.linalg.solve(H[1:, 1:], H[1:, 0])
    return schur / 4


@pytest.mark.parametrize("s", [0.2, 0.8])
def test_plate_squeeze_stiffness_matches_the_hand_derivation(s):
    # the derivation has no wall bending; scipy's trust-exact to 1e-5 N (its energy
    # comparisons stall near 1e-6 N, at the air's round-off, ~1e-11 N mm)
    p = PN.replace(module={"k_bend": 0.0}, solver={"gtol": 1e-5})
    k_hand = _plate_stiffness_by_hand(s, 1.0, 24.0)
    d, F = module_force_curve(s, p, max_compression=0.02, n_steps=4)
    k_sim = np.polyfit(d, F, 1)[0]
    assert k_sim == pytest.approx(k_hand, rel=2e-3)
    assert F[0] == pytest.approx(0.0, abs=1e-6)
    # the wall's bending stiffens the squeeze, a little
    d, F = module_force_curve(s, p.replace(module={"k_bend": 0.25}), max_compression=0.02,
                              n_steps=4)
    assert k_hand < np.polyfit(d, F, 1)[0] < 1.05 * k_hand


def _fd_check(net, lv, params, x):
    sc = P.spring_constants(net, lv, params)
    pat = P.hessian_pattern(net, modules=True)
    g = P.gradient(x, net, sc).reshape(-1)
    H = P.hessian(x, net, sc, pat).toarray()
    free = pat.free
    fd_g, fd_H = central_differences(x, net, sc, free)
    assert np.abs(g - fd_g).max() < 1e-6 * np.abs(g).max()
    assert np.abs(H - fd_H).max() < 1e-5 * np.abs(H).max()
    assert np.abs(H - H.T).max() < 1e-12 * np.abs(H).max()
    st = P.evaluate_state(x, net, sc, pat)
    assert st.E == pytest.approx(P.energy(x, net, sc), rel=1e-13)
    assert np.allclose(st.H.toarray(), H, rtol=1e-12, atol=1e-10)
    return sc, pat, H


def test_gradient_and_hessian_match_finite_differences_with_core_contacts():
    lay = hex7()
    lv = np.array([0.5, 1.0, 0.2, 0.5, 0.7, 0.5, 0.3])
    net = network_for(lay, PN, lv, sleeve=True)
    rng = np.random.default_rng(11)
    x = lattice_positions(net, 38.0) + rng.normal(scale=1.0, size=(net.n_nodes, 2))
    # two nodes pushed into their cores (20 mm), the contact active and off its kink
    for m, j in ((0, 0), (3, 2)):
        c = x[net.centre[m]]
        v = x[net.perimeter[m, j]] - c
        x[net.perimeter[m, j]] = c + 18.5 * v / np.linalg.norm(v)
    sc, pat, H = _fd_check(net, lv, PN, x)
    # the core's parts are in H: another k_core changes it
    other = P.hessian(x, net, P.spring_constants(net, lv, PN.replace(module={"k_core": 50.0})),
                      pat)
    assert np.abs(other.toarray() - H).max() > 0.1 * np.abs(H).max()
    # the wall's bending is ~1e-4 of H at 0.25 N mm/rad: checked on its own, dominant
    strong = PN.replace(module={"k_bend": 500.0, "k_core": 1.0})
    _, _, Hb = _fd_check(net, lv, strong, x)
    weak = P.hessian(x, net, P.spring_constants(
        net, lv, strong.replace(module={"k_bend": 0.0})), pat).toarray()
    assert np.abs(Hb - weak).max() > 0.1 * np.abs(Hb).max()
    # the PSD model is positive semidefinite and differs from H only by the dropped terms
    C = P.hessian(x, net, sc, pat, psd=True).toarray()
    assert np.linalg.eigvalsh(C).min() > -1e-9 * np.abs(C).max()


def test_energy_is_invariant_under_rigid_motions():
    lay = hex7()
    lv = np.linspace(0.1, 0.9, 7)
    net = network_for(lay, PN, lv)
    sc = P.spring_constants(net, lv, PN)
    x = lattice_positions(net, 36.0) + np.random.default_rng(5).normal(scale=0.7,
                                                                      size=(net.n_nodes, 2))
    th = 0.7
    Rm = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    y = x @ Rm.T + [13.0, -4.0]
    assert P.energy(y, net, sc) == pytest.approx(P.energy(x, net, sc), rel=1e-12)
    g = P.gradient(x, net, sc)
    assert np.abs(g.sum(axis=0)).max() < 1e-9 * np.abs(g).max()      # no net force
    torque = np.sum(x[:, 0] * g[:, 1] - x[:, 1] * g[:, 0])
    assert abs(torque) < 1e-8 * np.abs(g).max() * np.abs(x).max()


def _module_force_on_nodes(x, net, sc, m):
    """The force module m's own membrane springs and interior exert on each of its 6
    perimeter nodes (6, 2) [N], from the energies of that module alone."""
    keep = np.zeros(net.n_springs, dtype=bool)
    keep[net.membrane[m]] = True
    k = np.where(keep, sc.k, 0.0)
    t = sc.pneumatic
    one = P.PneumaticTerm(nodes=t.nodes[m:m + 1], n=t.n[m:m + 1], ambient=t.ambient,
                          depth=t.depth, core_radius=t.core_radius, k_core=t.k_core,
                          k_bend=t.k_bend)
    g = P.gradient(x, net, P.SpringConstants(k, sc.l0, pneumatic=one))
    return -g[net.perimeter[m]]


def test_newtons_third_law_at_the_contacts():
    lay = hex7()
    lv = np.array([0.5, 1.0, 0.5, 0.5, 0.5, 0.5, 0.5])
    net = network_for(lay, PN, lv)
    r = solve_equilibrium(net, lv, PN)
    sc = P.spring_constants(net, lv, PN)
    rd = sensor_readings(r.x, net, lv, PN)
    checked = 0
    for a in range(7):
        Fa = _module_force_on_nodes(r.x, net, sc, a)
        for j in range(6):
            b = int(net.neighbour[a, j])
            if b < 0:
                continue
            jb = (j + 3) % 6
            Fb = _module_force_on_nodes(r.x, net, sc, b)
            # the node is massless: what b pushes on a's node is minus what a pushes on b's
            assert np.abs(Fa[j] + Fb[jb]).max() < 1e-8
            # the sensor's normal squeeze is b's force on a along a's outward normal
            P6 = r.x[net.perimeter[a]]
            t_in = (P6[j] - P6[j - 1]) / np.linalg.norm(P6[j] - P6[j - 1])
            t_out = (P6[(j + 1) % 6] - P6[j]) / np.linalg.norm(P6[(j + 1) % 6] - P6[j])
            nrm = np.array([t_in[1] + t_out[1], -(t_in[0] + t_out[0])])
            nrm /= np.linalg.norm(nrm)
            assert rd.squeeze[a, j] == pytest.approx(-(Fb[jb] @ nrm), abs=1e-8)
            checked += 1
    assert checked == 24
    # the inflated neighbour squeezes the centre module at their contact
    j1 = int(np.flatnonzero(net.neighbour[0] == 1)[0])
    assert rd.squeeze[0, j1] > 0.5


def test_bad_combinations_are_refused():
    with pytest.raises(InputError, match="gas"):
        PN.replace(gas={"fraction": 0.5})
    with pytest.raises(InputError, match="core_radius"):
        PN.replace(module={"core_radius": 30.0})
    with pytest.raises(InputError, match="model"):
        PN.replace(module={"model": "balloon"})
    net = build_network(single())
    with pytest.raises(InputError, match="trf"):
        solve_equilibrium(net, [0.5], PN, solver="trf")


def test_the_pneumatic_preset_loads():
    p = load_params("pneumatic")
    assert p.module.pneumatic and p.sensor.compression == "squeeze"


def _cli(args):
    from foamsim import cli as foamsim_cli
    return foamsim_cli.main(args)


def test_every_module_reports_its_pressure_in_solve_simulate_and_surrogate(tmp_path):
    """The pressure sensor: `foamsim solve` JSON, `simulate`'s pressure_log.csv and npz,
    `surrogate --pressure-out`; the inflating module's pressure rises with its level, each
    the free-module value of its level before anything moves (hand: 2 T / (sqrt(3) R depth))."""
    import csv
    import json
    out = tmp_path / "s.json"
    assert _cli(["solve", "--params", "pneumatic", "--layout", "hex7", "--setpoints", "0.5",
                 "--out", str(out)]) == 0
    d = json.loads(out.read_text())
    R, dp = _free_module_by_hand(0.5, 1.0, 27.0)
    assert d["model"] == "pneumatic"
    assert [m["pressure"] for m in d["modules"]] == pytest.approx([1e3 * dp] * 7, rel=1e-6)
    sched = tmp_path / "sched.csv"
    sched.write_text("time_s,module,target_level\n0.0,1,1.0\n")
    sim = tmp_path / "sim"
    assert _cli(["simulate", "--params", "pneumatic", "--layout", "hex7", "--sleeve",
                 "--initial", "0.5", "--schedule", str(sched), "--duration", "3",
                 "--out", str(sim)]) == 0
    rows = list(csv.DictReader((sim / "pressure_log.csv").open()))
    assert set(rows[0]) == {"trial", "time_s", "module", "pressure_kpa"}
    p1 = [float(r["pressure_kpa"]) for r in rows if r["module"] == "1"]
    assert p1[0] == pytest.approx(1e3 * dp, rel=1e-6) and p1[-1] > p1[0] + 0.5
    npz = np.load(sim / "sensor_log.npz")
    assert npz["pressure"].shape == npz["levels"].shape
    assert _cli(["simulate", "--layout", "hex7", "--initial", "0.5", "--schedule", str(sched),
                 "--duration", "1", "--out", str(tmp_path / "spring")]) == 0
    assert not (tmp_path / "spring" / "pressure_log.csv").exists()   # no air: no sensor
    po = tmp_path / "p.csv"
    assert _cli(["surrogate", "--params", "pneumatic", "--effects", "leak", "--trials", "2",
                 "--out", str(tmp_path / "d.csv"), "--pressure-out", str(po)]) == 0
    rows = list(csv.DictReader(po.open()))
    assert {r["trial"] for r in rows} == {"0", "1"}
    assert _cli(["surrogate", "--trials", "2", "--out", str(tmp_path / "e.csv"),
                 "--pressure-out", str(tmp_path / "q.csv")]) == 2
    assert not (tmp_path / "e.csv").exists() and not (tmp_path / "q.csv").exists()


def test_diagnose_runs_on_the_pneumatic_base(tmp_path):
    """The diagnosis with the pneumatic model as its base, on a synthetic leak made by the
    same model (a check of the path, not of the model): its refit candidates are the
    pneumatic model's, and the leak is found."""
    import json
    data = tmp_path / "d.csv"
    assert _cli(["surrogate", "--params", "pneumatic", "--effects", "leak", "--trials", "3",
                 "--seed", "5", "--out", str(data)]) == 0
    out = tmp_path / "diag"
    assert _cli(["diagnose", "--data", str(data), "--params", "pneumatic", "--no-png",
                 "--out", str(out)]) == 0
    d = json.loads((out / "diagnosis.json").read_text())
    assert "leak" in d["selected_effects"]
    assert "k_internal_min" not in json.dumps(d)        # inert on this model: not offered
