"""Equilibrium solvers: closed forms, agreement of fast and trf, saddles, the boundary."""
import warnings

import numpy as np
import scipy.sparse as sp
import pytest

from spring_model import layout as L
from spring_model import newton, physics as P
from spring_model.errors import ConvergenceError, InputError
from spring_model.network import build_network, lattice_positions, network_for
from spring_model.params import default_params, free_radius, k_internal_of_level, radius_of_level
from studies.report import module_radii
from spring_model.sensors import sensor_readings
from spring_model.solvers import FastSolver, LinearAlgebra, HAVE_CHOLMOD
from spring_model.equilibrium import solve_equilibrium

PARAMS = default_params()


@pytest.mark.parametrize("solver", ["fast", "trf"])
@pytest.mark.parametrize("s", [0.0, 0.3, 1.0])
def test_free_module_radius_closed_form(solver, s):
    m = PARAMS.module
    ki = k_internal_of_level(s, m)
    expect = (ki * radius_of_level(s, m) + m.k_membrane * m.membrane_rest_length) / (ki + m.k_membrane)
    net = build_network(L.single())
    x0 = lattice_positions(net, 30.0)       # start away from it
    res = solve_equilibrium(net, [s], PARAMS, x0=x0, solver=solver)
    assert module_radii(res.x, net)[0] == pytest.approx(expect, rel=1e-7)
    assert float(free_radius(s, m)) == pytest.approx(expect)
    assert res.gradient_norm <= PARAMS.solver.gtol
    # the anchor edge is held at 0 deg
    d = res.x[net.anchor_edge_node] - res.x[net.anchor]
    assert d[1] == 0.0 and d[0] > 0


def test_uniform_sheet_is_the_lattice_at_the_free_radius():
    lay = L.sheet(6, 5)
    net = build_network(lay)
    s = np.full(lay.n_modules, 0.6)
    x0 = lattice_positions(net, 40.0)
    res = solve_equilibrium(net, s, PARAMS, x0=x0)
    r = float(free_radius(0.6, PARAMS.module))
    assert np.allclose(module_radii(res.x, net), r, rtol=1e-8)
    d = res.x[net.centre] - res.x[net.centre[0]]
    assert np.allclose(d, lay.centres * 2 * r, atol=1e-6)
    assert res.in_regime


def _agree(net, levels, params=PARAMS):
    rf = solve_equilibrium(net, levels, params, solver="fast")
    rt = solve_equilibrium(net, levels, params, solver="trf")
    _, lf = P.spring_geometry(rf.x, net)
    _, lt = P.spring_geometry(rt.x, net)
    of = sensor_readings(rf.x, net, levels, params).output
    ot = sensor_readings(rt.x, net, levels, params).output
    return np.abs(lf / lt - 1).max(), np.abs(of / ot - 1).max(), rf, rt


def test_fast_and_trf_agree_on_the_cluster():
    lay = L.hex7()
    levels = np.random.default_rng(7).uniform(0, 1, 7)
    net = network_for(lay, PARAMS, levels, sleeve=True)
    dl, do, rf, rt = _agree(net, levels)
    assert dl < 1e-6 and do < 1e-6, (dl, do)
    assert rf.energy == pytest.approx(rt.energy, rel=1e-9)


def test_fast_and_trf_agree_on_the_209_sheet():
    lay = L.sheet(19, 11)
    levels = L.bent_levels(lay)
    net = network_for(lay, PARAMS, levels)
    dl, do, rf, rt = _agree(net, levels)
    # Spring lengths agree to 1e-6. Sensor outputs (sums of extension differences) agree to
    # ~2e-6 only: trf cannot get below max|dE/dx| ~ 1e-6 N here (its steps are accepted by
    # comparing costs ~1e5 N mm in float64). The error is trf's: fast at gtol 1e-5 and at
    # 1e-10 agree to < 5e-7.
    assert dl < 1e-6 and do < 6e-6, (dl, do)
    # (the default magnitude reading sums internal-spring loads of ~25 N, so trf's residual
    # shows more in it: 5.0e-6 measured; the vector reading 2.1e-6)
    assert rf.in_regime and rt.in_regime
    tight = solve_equilibrium(net, levels, PARAMS.replace(solver={"gtol": 1e-10}))
    o1 = sensor_readings(rf.x, net, levels, PARAMS).output
    o2 = sensor_readings(tight.x, net, levels, PARAMS).output
    assert np.abs(o1 / o2 - 1).max() < 5e-7


def test_energy_never_increases_and_warm_start_is_cheap():
    lay = L.sheet(8, 5)
    levels = L.bent_levels(lay)
    net = network_for(lay, PARAMS, levels)
    ws = FastSolver(net)
    cold = solve_equilibrium(net, levels, PARAMS, workspace=ws)
    h = np.array(cold.energy_history)
    # accepted steps never raise E beyond its summation round-off (1e3 eps E)
    assert (np.diff(h) <= 1e3 * np.finfo(float).eps * h[:-1]).all()
    assert h[-1] < h[0]
    s2 = np.clip(levels + np.random.default_rng(0).uniform(-0.01, 0.01, len(levels)), 0, 1)
    warm = solve_equilibrium(net, s2, PARAMS, x0=cold.x, workspace=ws)
    again = solve_equilibrium(net, s2, PARAMS)          # cold, fresh workspace
    assert warm.iterations < cold.iterations
    _, lw = P.spring_geometry(warm.x, net)
    _, la = P.spring_geometry(again.x, net)
    assert np.abs(lw / la - 1).max() < 1e-6


LINE_SADDLE = np.array([0.0, 30, 20, -20, -30, -20, 20])     # single module on the x axis


def _line_start():
    x0 = np.zeros((7, 2))
    x0[:, 0] = LINE_SADDLE
    return x0


def _record_saddles(monkeypatch):
    """Wrap newton.escape to record the energy and lowest Hessian eigenvalue of every
    saddle the SciPy backend leaves."""
    from spring_model import newton
    seen, escape = [], newton.escape

    def spy(bk, st, nc):
        seen.append((st.E, np.linalg.eigvalsh(st.H.toarray()).min()))
        return escape(bk, st, nc)
    monkeypatch.setattr(newton, "escape", spy)
    return seen


def _assert_certified_minimum(res, net, levels, params=PARAMS):
    sc = P.spring_constants(net, levels, params)
    pat = P.hessian_pattern(net)
    g = P.gradient(res.x, net, sc).reshape(-1)[pat.free]
    assert np.abs(g).max() <= params.solver.gtol
    assert np.linalg.eigvalsh(P.hessian(res.x, net, sc, pat).toarray()).min() > 0
    h = np.array(res.energy_history)
    assert (np.diff(h) <= 1e3 * np.finfo(float).eps * np.abs(h[:-1])).all()


def test_saddle_start_is_not_reported_converged():
    # Every node on the x axis: by symmetry no step leaves the line, so a solver finds the
    # 1-D stationary point, where the 2-D Hessian is indefinite. trf must refuse it; fast
    # without saddle escapes too.
    net = build_network(L.single())
    with pytest.raises(ConvergenceError, match="not a minimum|saddle"):
        solve_equilibrium(net, [0.5], PARAMS, x0=_line_start(), solver="trf")
    with pytest.raises(ConvergenceError, match="not a minimum|saddle"):
        solve_equilibrium(net, [0.5], PARAMS, x0=_line_start(),
                          workspace=FastSolver(net, max_escapes=0))


@pytest.mark.parametrize("dense", [True, False])
def test_fast_solver_escapes_a_saddle_to_a_certified_minimum(dense, monkeypatch):
    # From the line saddle (single module; hex7 with LOBPCG preconditioned by the PSD model's
    # factor instead of a dense eigensolver) the fast solver steps along negative curvature
    # and goes on to a certified minimum of lower energy: here the folded module (every
    # spring near its rest length, centre outside its hexagon), reported out of regime.
    from spring_model import solvers as S
    if dense:
        net, levels = build_network(L.single()), [0.5]
        x0 = _line_start()
    else:
        monkeypatch.setattr(S, "ESCAPE_DENSE_MAX", 0)
        lay = L.hex7()
        net, levels = build_network(lay), np.full(7, 0.5)
        x0 = lattice_positions(net, 38.0) * np.array([1.0, 0.0])
    ws = FastSolver(net)
    saddles = _record_saddles(monkeypatch)
    with pytest.warns(RuntimeWarning, match="regime"):
        res = solve_equilibrium(net, levels, PARAMS, x0=x0, workspace=ws)
    assert res.saddle_escapes == len(saddles) >= 1
    assert saddles[0][1] < 0                          # it was a saddle
    assert res.energy < min(E for E, _ in saddles)
    _assert_certified_minimum(res, net, levels)
    assert not res.in_regime and "outside their hexagon" in res.regime_messages[-1]


def test_cold_start_at_a_buckling_saddle_escapes(monkeypatch):
    # Stiff membranes with a short rest length crush a deflated 2 x 2 sheet: the symmetric
    # lattice (the cold start) is stationary, and each hub, squeezed by six internal springs
    # below half their rest length, is unstable (negative curvature: it buckles). The fast
    # solver leaves that saddle to a certified minimum of lower energy (outside the regime,
    # as the crushed lattice is too, and said so).
    lay = L.sheet(2, 2)
    net = build_network(lay)
    p = PARAMS.replace(module={"k_membrane": 50.0, "membrane_rest_length": 10.0})
    levels = np.zeros(lay.n_modules)
    saddles = _record_saddles(monkeypatch)
    with pytest.warns(RuntimeWarning, match="regime"):
        res = solve_equilibrium(net, levels, p)
    assert res.saddle_escapes == len(saddles) >= 1 and saddles[0][1] < 0
    assert res.energy < saddles[0][0]
    _assert_certified_minimum(res, net, levels, p)
    assert not res.in_regime
    # without escapes it is refused, as before
    with pytest.raises(ConvergenceError, match="not a minimum"):
        solve_equilibrium(net, levels, p, workspace=FastSolver(net, max_escapes=0))


def test_hub_pushed_outside_its_rim_is_never_a_silent_answer():
    # From a hub outside its rim the solver may find the folded local minimum (a true
    # minimum of the spring energy, outside the paper's regime) or fail; it must never
    # return it as an in-regime answer, and must say so.
    net = build_network(L.single())
    x0 = lattice_positions(net, 35.0)
    x0[0] = [60.0, 10.0]
    for solver in ("fast", "trf"):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                res = solve_equilibrium(net, [0.5], PARAMS, x0=x0, solver=solver)
            except ConvergenceError:
                continue
        if res.in_regime:
            assert module_radii(res.x, net)[0] == pytest.approx(
                float(free_radius(0.5, PARAMS.module)))
        else:
            assert any("regime" in str(w.message) for w in caught)
            sc = P.spring_constants(net, [0.5], PARAMS)
            H = P.hessian(res.x, net, sc, P.hessian_pattern(net)).toarray()
            assert np.linalg.eigvalsh(H).min() > 0      # it is a genuine minimum


def test_cholmod_and_superlu_agree_on_definiteness():
    net = build_network(L.hex7())
    sc = P.spring_constants(net, np.full(7, 1.0), PARAMS)
    pat = P.hessian_pattern(net)
    backends = ["superlu"] + (["cholmod"] if HAVE_CHOLMOD else [])
    H_bad = P.hessian(lattice_positions(net, 30.0), net, sc, pat)
    res = solve_equilibrium(net, np.full(7, 1.0), PARAMS)
    H_good = P.hessian(res.x, net, sc, pat)
    for b in backends:
        la = LinearAlgebra(b)
        assert la.factor_spd(H_bad) is None
        F = la.factor_spd(H_good)
        rhs = np.arange(H_good.shape[0], dtype=float)
        assert np.allclose(H_good @ F.solve(rhs), rhs, atol=1e-8)


def test_fast_solver_with_superlu_backend():
    lay = L.sheet(4, 3)
    levels = L.bent_levels(lay)
    net = network_for(lay, PARAMS, levels)
    a = solve_equilibrium(net, levels, PARAMS, workspace=FastSolver(net, backend="superlu"))
    b = solve_equilibrium(net, levels, PARAMS)
    assert np.abs(a.x - b.x).max() < 1e-6


def test_strain_limiting_boundary_switches_on_and_off():
    lay = L.hex7()
    net = network_for(lay, PARAMS, np.full(7, 0.5))
    free = solve_equilibrium(net, np.full(7, 0.5), PARAMS)
    P_max = 0.95 * free.perimeter
    p = PARAMS.replace(boundary={"max_perimeter": P_max})
    on = solve_equilibrium(net, np.full(7, 0.5), p)
    assert on.boundary_active
    assert on.perimeter == pytest.approx(P_max, rel=2e-2)
    assert on.perimeter < free.perimeter
    # deflate: the boundary goes slack and is removed, warm from the constrained state
    off = solve_equilibrium(net, np.full(7, 0.1), p, x0=on.x, boundary_active=True)
    assert not off.boundary_active and off.perimeter < P_max
    ref = solve_equilibrium(net, np.full(7, 0.1), PARAMS)
    assert np.abs(P.spring_geometry(off.x, net)[1] / P.spring_geometry(ref.x, net)[1] - 1).max() < 1e-6
    # stiffer boundary springs hold the perimeter closer to P (penalty error ~ k / K)
    stiff = solve_equilibrium(net, np.full(7, 0.5), p.replace(boundary={"stiffness": 1e4}))
    assert abs(stiff.perimeter - P_max) < abs(on.perimeter - P_max) / 10


def test_link_attachment_approaches_shared_nodes():
    lay = L.hex7()
    levels = np.linspace(0.2, 0.8, 7)
    shared = solve_equilibrium(network_for(lay, PARAMS, levels), levels, PARAMS)
    p = PARAMS.replace(attachment={"mode": "link", "k_link": 1e4})
    netl = network_for(lay, p, levels)
    link = solve_equilibrium(netl, levels, p)
    assert netl.attachment == "link"
    assert np.abs(link.x[netl.centre] - shared.x[:7]).max() < 1e-2


def test_out_of_regime_warns():
    # a short membrane pulls a deflated module below r_min: r* = 25.25 mm < 27 mm
    net = build_network(L.single())
    p = PARAMS.replace(module={"membrane_rest_length": 20.0})
    with pytest.warns(RuntimeWarning, match="regime"):
        res = solve_equilibrium(net, [0.0], p)
    assert not res.in_regime and "shorter than r_min" in res.regime_messages[0]


def test_unstable_lattice_is_detected_as_a_saddle():
    # Stiff short membranes crush two joined modules to r* = 20.4 mm; the symmetric lattice
    # there is stationary (gradient ~1e-13), but the two modules share one node: the reduced
    # Hessian is singular (a hinge, lowest eigenvalue ~1e-14, no negative curvature to escape
    # along), so it is refused, escapes or not.
    net = build_network(L.sheet(2, 1))
    p = PARAMS.replace(module={"k_membrane": 50.0, "membrane_rest_length": 20.0})
    with pytest.raises(ConvergenceError, match="saddle"):
        solve_equilibrium(net, [0.0, 0.0], p)


def test_bad_solver_inputs():
    net = build_network(L.single())
    with pytest.raises(InputError, match="solver 'newton'"):
        solve_equilibrium(net, [0.5], PARAMS, solver="newton")
    with pytest.raises(InputError, match="expected a level"):
        solve_equilibrium(net, [np.nan], PARAMS)
    with pytest.raises(InputError, match="shape"):
        solve_equilibrium(net, [0.5, 0.5], PARAMS)
    with pytest.raises(InputError, match="x0"):
        solve_equilibrium(net, [0.5], PARAMS, x0=np.zeros((3, 2)))


def test_single_node_hinge_is_refused_as_a_mechanism():
    # Two modules joined by one shared node can rotate about it at no cost: the reduced
    # Hessian is singular, so there is no strict minimum to report.
    net = build_network(L.sheet(2, 1))
    with pytest.raises(ConvergenceError, match="mechanism"):
        solve_equilibrium(net, [0.3, 0.6], PARAMS)


def test_warm_solves_follow_a_snap_through():
    # Consensus (Eq. 3) on the bent sheet with 20 modules held: at the 15th step the sheet
    # snaps (nodes move up to 35 mm). The PSD-model steps alone needed 268 Newton steps there
    # (past the 200 cap); the trust-region CG follows the negative curvature.
    from spring_model.layout import bent_levels, sheet
    lay = sheet(19, 11)
    s = bent_levels(lay)
    net = network_for(lay, PARAMS, s)
    stuck = np.zeros(209, bool)
    stuck[[0, 2, 3, 39, 40, 45, 47, 49, 71, 77, 82, 115, 141, 145, 155, 164, 190, 193, 194,
           195]] = True
    deg = (lay.neighbour >= 0).sum(1)
    ws = FastSolver(net)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        r = solve_equilibrium(net, s, PARAMS, workspace=ws)
        pv = PARAMS.replace(sensor={"compression": "vector"})   # eps* = 15.4945 in this reading
        for _ in range(15):
            eps = sensor_readings(r.x, net, s, pv).module_strain
            s = np.where(stuck, s, np.clip(s + 0.001 * deg * (15.4945 - eps), 0, 1))
            r = solve_equilibrium(net, s, PARAMS, x0=r.x, workspace=ws)
    assert r.iterations < 100 and r.in_regime


def test_answers_certified_by_the_kept_factor_are_minima():
    # Warm solves after small level steps are certified without refactorising when every
    # spring's Hessian block exceeds the kept (verified) matrix's by a PSD amount; check that
    # such answers really have a positive definite reduced Hessian, in the public gauge too.
    lay = L.sheet(6, 4)
    levels = L.bent_levels(lay)
    net = network_for(lay, PARAMS, levels)
    ws = FastSolver(net)
    r = solve_equilibrium(net, levels, PARAMS, workspace=ws)
    rng = np.random.default_rng(5)
    pat = P.hessian_pattern(net)
    for _ in range(6):
        levels = np.clip(levels + rng.uniform(-0.002, 0.002, len(levels)), 0, 1)
        kept = ws.certified_by_kept_factor
        r = solve_equilibrium(net, levels, PARAMS, x0=r.x, workspace=ws)
        sc = P.spring_constants(net, levels, PARAMS)
        for x, p in ((ws.to_internal(r.x), ws.pattern), (r.x, pat)):
            H = P.hessian(x, net, sc, p).toarray()
            assert np.linalg.eigvalsh(H).min() > 0
    assert ws.certified_by_kept_factor > kept or ws.certified_by_kept_factor >= 3


def test_kept_certificate_does_not_cover_a_saddle():
    # A workspace holding a verified factor from a good solve must not certify a point whose
    # Hessian is indefinite (every node on a line, as in the saddle test above); the failed
    # certificate drops the kept factor.
    net = build_network(L.single())
    ws = FastSolver(net)
    solve_equilibrium(net, [0.5], PARAMS, workspace=ws)
    assert ws.certificate.cert_blocks is not None
    x0 = _line_start()
    sc = P.spring_constants(net, [0.5], PARAMS)
    st = ws.state_at(ws.to_internal(x0), sc)
    assert np.linalg.eigvalsh(st.H.toarray()).min() < 0
    assert not newton.covers(ws, st.blocks, ws.certificate.cert_blocks)
    assert not ws.certificate.certify(ws, st) and ws.factor is None
    # the solve from there does not stop at the saddle: it escapes to a certified minimum
    with pytest.warns(RuntimeWarning, match="regime"):
        res = solve_equilibrium(net, [0.5], PARAMS, x0=x0, workspace=ws)
    assert res.saddle_escapes >= 1
    _assert_certified_minimum(res, net, [0.5])


def test_certificate_margins_cover_only_psd_changes():
    lay = L.sheet(3, 2)
    levels = L.bent_levels(lay)
    net = network_for(lay, PARAMS, levels)
    ws = FastSolver(net)
    r = solve_equilibrium(net, levels, PARAMS, workspace=ws)
    sc = P.spring_constants(net, levels, PARAMS)
    st = P.evaluate_state(ws.to_internal(r.x), net, sc, ws.pattern)
    M = ws.certificate.cert_blocks

    def covers(blocks):
        return newton.covers(ws, blocks, M)
    assert covers(st.blocks)                    # the certified state itself
    S = net.n_springs
    worse = st.blocks.copy()
    worse[0] -= 1.0                             # one spring's Kxx drops by 1 N/mm
    assert not covers(worse)
    skew = st.blocks.copy()
    skew[S + 3] += 10.0                          # a large Kxy change is indefinite
    assert not covers(skew)


def test_factorisation_follows_the_matrix_pattern():
    # CHOLMOD's numeric factorisation assumes the analysed pattern; a matrix whose pattern
    # differs (here: analysed without some off-diagonal entries, as `A + shift * I` drops
    # explicit zeros) must be analysed afresh: the supernodal factorisation (this size and
    # up) reported such a positive definite H "not positive definite" (cold 5k-module sheets
    # ended as false saddles).
    lay = L.sheet(24, 20)
    net = build_network(lay)
    lv = np.full(lay.n_modules, 0.5)
    res = solve_equilibrium(net, lv, PARAMS)
    sc = P.spring_constants(net, lv, PARAMS)
    H = P.hessian(res.x, net, sc, P.hessian_pattern(net))
    C = sp.triu(H, 1).tocoo()
    k = np.flatnonzero(C.data != 0)[::7]
    A = H.tolil()
    A[C.row[k], C.col[k]] = 0.0
    A[C.col[k], C.row[k]] = 0.0
    A = A.tocsc()
    A.eliminate_zeros()
    rhs = np.ones(H.shape[0])
    for b in ["superlu"] + (["cholmod"] if HAVE_CHOLMOD else []):
        la = LinearAlgebra(b)
        la.factor_spd(A + 10 * abs(H).max() * sp.identity(H.shape[0], format="csc"))
        F = la.factor_spd(H)
        assert F is not None and np.allclose(H @ F.solve(rhs), rhs, atol=1e-8)


def test_shifted_model_keeps_the_pattern():
    # explicit zeros in the Hessian (the xy entries of axis-aligned springs) stay stored
    lay = L.sheet(4, 3)
    net = build_network(lay)
    ws = FastSolver(net)
    sc = P.spring_constants(net, np.full(lay.n_modules, 0.5), PARAMS)
    x = ws.to_internal(lattice_positions(net, 40.0))
    Hc = P.hessian(x, net, sc, ws.pattern, psd=True)
    Hc.data[np.flatnonzero(Hc.indices != np.repeat(np.arange(Hc.shape[0]), np.diff(Hc.indptr)))[:6]] = 0.0
    B = ws._shifted(Hc, 2.0)
    assert np.array_equal(B.indices, ws.pattern.indices)
    assert np.allclose((B - Hc).toarray(), 2.0 * np.eye(ws.pattern.size))


def test_workspace_adaptive_state_is_explicit_and_resettable():
    """A used workspace answers to the tolerance of a fresh one; after reset() bit for bit."""
    from spring_model.layout import bent_levels
    lay = L.sheet(6, 4)
    s0 = bent_levels(lay)
    net = network_for(lay, PARAMS, s0)
    ws = FastSolver(net)
    fresh = ws.adaptive_state()
    assert fresh["has_factor"] is False and fresh["factorisations"] == 0
    rng = np.random.default_rng(3)
    r = solve_equilibrium(net, s0, PARAMS, workspace=ws)
    for _ in range(5):          # a history: warm solves from other states
        r = solve_equilibrium(net, np.clip(s0 + rng.uniform(-0.05, 0.05, len(s0)), 0, 1),
                              PARAMS, x0=r.x, workspace=ws)
    assert ws.adaptive_state()["has_factor"] is True
    target = np.clip(s0 + 0.02, 0, 1)
    used = solve_equilibrium(net, target, PARAMS, workspace=ws)
    new = solve_equilibrium(net, target, PARAMS, workspace=FastSolver(net))
    assert np.abs(used.x - new.x).max() < 1e-4
    ws.reset()
    assert ws.adaptive_state() == fresh
    again = solve_equilibrium(net, target, PARAMS, workspace=ws)
    assert np.array_equal(again.x, new.x)


def test_large_sheet_refactors_after_a_long_cg_and_keeps_the_answer(monkeypatch):
    # On a large sheet a Newton step whose CG took >= REFACTOR_CG iterations gets a
    # fresh factor: more factorisations, fewer CG iterations, the same certified minimum.
    from spring_model import solvers
    lay = L.square_sheet(3000)
    levels = np.random.default_rng(1).uniform(0.2, 0.8, lay.n_modules)
    params = PARAMS.replace(solver={"gtol": 1e-9})
    net = network_for(lay, params, levels)
    runs = {}
    for rule in (solvers.REFACTOR_CG, 10 ** 9):
        monkeypatch.setattr(solvers, "REFACTOR_CG", rule)
        ws = FastSolver(net)
        assert ws.pattern.size > solvers.MARGIN_UNIFORM_MAX_DOFS
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            r = solve_equilibrium(net, levels, params, workspace=ws)
        runs[rule] = (r.x, ws.factorisations, ws.cg_iterations)
    (x_on, f_on, cg_on), (x_off, f_off, cg_off) = runs.values()
    assert f_on > f_off and cg_on < cg_off
    assert np.abs(x_on - x_off).max() < 1e-8


def test_large_sheet_keeps_one_factor_alive_at_a_time(monkeypatch):
    # Above MARGIN_UNIFORM_MAX_DOFS no factorisation may start while an earlier factor is
    # still referenced (two CHOLMOD factors of a 1e5-module sheet are +0.7 GB).
    import gc
    import weakref
    from spring_model import solvers
    lay = L.square_sheet(3000)
    levels = np.random.default_rng(1).uniform(0.2, 0.8, lay.n_modules)
    net = network_for(lay, PARAMS, levels)
    made, alive_at_start = [], []
    orig = solvers.LinearAlgebra.factor_spd

    def counting(self, H, certify=True):
        gc.collect()
        alive_at_start.append(sum(r() is not None for r in made))
        f = orig(self, H, certify)
        if f is not None:
            made.append(weakref.ref(f))
        return f

    monkeypatch.setattr(solvers.LinearAlgebra, "factor_spd", counting)
    ws = FastSolver(net)
    assert ws.pattern.size > solvers.MARGIN_UNIFORM_MAX_DOFS and not ws.two_factors
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        solve_equilibrium(net, levels, PARAMS, workspace=ws)
    assert len(alive_at_start) >= 3 and ws.factorisations >= 3
    assert max(alive_at_start) == 0, alive_at_start


def test_a_workspace_with_a_history_returns_the_fresh_answer():
    # The Newton path is a function of the problem alone: a workspace that has solved other
    # states (its kept factor, certificate and margins from them) returns the answer of a
    # fresh workspace, node by node, in as many Newton steps.
    lay = L.sheet(12, 8)
    target = np.random.default_rng(8).uniform(0.2, 0.8, lay.n_modules)
    p = PARAMS.replace(solver={"gtol": 1e-9})
    net = network_for(lay, p, target)
    fresh = solve_equilibrium(net, target, p, workspace=FastSolver(net))
    used = FastSolver(net)
    r = solve_equilibrium(net, L.bent_levels(lay), p, workspace=used)
    for s in (0.3, 0.7):
        r = solve_equilibrium(net, np.full(lay.n_modules, s), p, x0=r.x, workspace=used)
    assert used.factorisations > 0 and used.adaptive_state()["factor_certifies"]
    again = solve_equilibrium(net, target, p, workspace=used)
    assert again.iterations == fresh.iterations
    assert np.abs(again.x - fresh.x).max() < 1e-9
