"""Envelope and leave-one-family-out folds, metrics, calibration against a known reference."""
import warnings

import numpy as np
import pytest

from comparisons.bound.calibrate import (QUANTITIES_FITTED, SpringEvaluator, calibrate,
                                         with_theta)
from comparisons.bound.configs import FAMILIES, envelope, folds, nearest_calibration
from comparisons.bound.metrics import error_stats, stats_by_class
from comparisons.bound.quantities import fitted_quantities, spring_quantities
from spring_model.layout import hex7
from spring_model.network import network_for
from spring_model.params import default_params
from spring_model.equilibrium import solve_equilibrium

PARAMS = default_params()


def test_envelope_families_and_folds_never_overlap():
    cfgs = envelope()
    assert len(cfgs) >= 35
    assert {c.family for c in cfgs} == set(FAMILIES)
    assert len({c.id for c in cfgs}) == len(cfgs)
    fds = folds(cfgs)
    assert [f.withheld_family for f in fds] == list(FAMILIES)
    by_id = {c.id: c for c in cfgs}
    for f in fds:
        assert not set(f.withheld) & set(f.calibration)
        assert set(f.withheld) | set(f.calibration) == set(by_id)
        assert {by_id[i].family for i in f.withheld} == {f.withheld_family}
        assert f.withheld_family not in {by_id[i].family for i in f.calibration}
    # every configuration is withheld exactly once
    held = [i for f in fds for i in f.withheld]
    assert sorted(held) == sorted(by_id)


def test_unequal_family_has_strongly_unequal_neighbours_and_is_not_one_neighbour():
    from spring_model.layout import parse_layout
    from spring_model.network import build_network
    cfgs = [c for c in envelope() if c.family == "unequal"]
    assert len(cfgs) >= 6 and {c.sleeve for c in cfgs} == {True, False}
    one = [c for c in envelope() if c.family == "one_neighbour"]
    for c in cfgs:
        net = build_network(parse_layout(c.layout))
        lv = np.array(c.levels)
        nb = net.neighbour
        d = np.abs(lv[:, None] - np.where(nb >= 0, lv[np.maximum(nb, 0)], lv[:, None]))
        assert (d >= 0.5 - 1e-9).sum() >= 4, c.id            # >= 2 touching pairs, both sides
        assert all(c.levels != o.levels for o in one)
    near = nearest_calibration(cfgs[0], one)
    assert near["config"] in {o.id for o in one} and near["max_level_difference"] >= 0.4


def test_error_stats_zero_and_known_perturbation():
    assert error_stats(np.zeros(10)) == {"max": 0.0, "p95": 0.0, "rms": 0.0, "n": 10}
    e = np.array([3.0, -4.0])
    s = error_stats(e)
    assert s["max"] == 4.0 and s["rms"] == pytest.approx(np.sqrt(12.5))
    with pytest.raises(ValueError):
        error_stats([np.nan])


def test_stats_by_class_splits_sensor_classes():
    lv = np.full(7, 0.5)
    net = network_for(hex7(), PARAMS, lv, sleeve=True)
    r = solve_equilibrium(net, lv, PARAMS)
    q = spring_quantities(r.x, net, lv, PARAMS)
    same = stats_by_class([q], [q], ["membrane_strain", "radius"])
    assert same["membrane_strain"]["all"]["max"] == 0.0
    shifted = dict(q, membrane_strain=q["membrane_strain"] + 0.01 * (q["sensor_class"] == 2))
    st = stats_by_class([shifted], [q], ["membrane_strain"])["membrane_strain"]
    assert st["sleeve"]["max"] == pytest.approx(0.01) and st["neighbour"]["max"] == 0.0
    assert st["sleeve"]["n"] == 18 and st["neighbour"]["n"] == 24 and st["free"]["n"] == 0


def test_contact_force_balances_across_a_shared_node():
    # Newton's third law at a shared node: what module 0 pushes into module k equals what
    # module k pushes back, radial directions opposite along the line of centres.
    lv = np.array([0.5, 0.9, 0.5, 0.5, 0.5, 0.5, 0.5])
    net = network_for(hex7(), PARAMS, lv)
    r = solve_equilibrium(net, lv, PARAMS)
    q = spring_quantities(r.x, net, lv, PARAMS)
    assert q["contact_force"][0, 0] == pytest.approx(q["contact_force"][1, 3], rel=1e-4)
    assert q["contact_force"][0, 0] > 0                           # squeezed
    assert np.isnan(q["contact_force"][q["sensor_class"] == 1]).all()   # undefined when free


def test_fitted_quantities_equal_the_full_ones_on_an_asymmetric_sleeved_state():
    # the calibration reads fitted_quantities; the bound reports spring_quantities
    lv = np.array([0.5, 1.0, 0.2, 0.5, 0.8, 0.5, 0.3])
    net = network_for(hex7(), PARAMS, np.full(7, 0.5), sleeve=True)
    r = solve_equilibrium(net, lv, PARAMS)
    full, fit = spring_quantities(r.x, net, lv, PARAMS), fitted_quantities(r.x, net, lv, PARAMS)
    assert set(fit) == set(QUANTITIES_FITTED)
    for q in QUANTITIES_FITTED:
        np.testing.assert_allclose(fit[q], full[q], rtol=1e-13, atol=1e-13, err_msg=q)
    assert np.ptp(fit["membrane_strain"]) > 0.05          # the state is far from uniform
    from spring_model.sensors import sensor_readings       # independent: Eq. (1)'s own strain
    np.testing.assert_allclose(fit["membrane_strain"],
                               sensor_readings(r.x, net, lv, PARAMS).membrane_strain,
                               rtol=1e-13, atol=1e-13)


def test_implicit_derivatives_match_finite_differences_of_solves():
    # two independent routes to d(quantity)/d(log k_i): implicit (no solves) vs central
    # differences of tight equilibria, on a sleeved asymmetric hex7 and the bent sheet
    cfgs = [c for c in envelope() if c.id in ("unequal_pair_sleeve", "bent_sheet_bent")]
    th = np.array([2.0, 8.0])
    curves = [lambda t, j=j: with_theta(PARAMS, th * np.exp(t * np.eye(2)[j])) for j in (0, 1)]
    _, d = SpringEvaluator(cfgs, PARAMS).jacobian(curves)
    h = 1e-4
    for j in (0, 1):
        qp = SpringEvaluator(cfgs, PARAMS).quantities(curves[j](h), fitted_only=True)
        qm = SpringEvaluator(cfgs, PARAMS).quantities(curves[j](-h), fitted_only=True)
        for i in range(len(cfgs)):
            for q in QUANTITIES_FITTED:
                fd = (qp[i][q] - qm[i][q]) / (2 * h)
                assert np.abs(fd).max() > 1e-3, (cfgs[i].id, j, q)      # not a trivial zero
                np.testing.assert_allclose(d[i][j][q], fd, atol=3e-5 * np.abs(fd).max(),
                                           err_msg=f"{cfgs[i].id} {j} {q}")


@pytest.mark.parametrize("method", ["nelder-mead", "trf"])
def test_calibration_recovers_known_parameters_from_a_spring_reference(method):
    cfgs = [c for c in envelope() if c.family in ("one_neighbour", "random7")][:6]
    truth = (2.5, 7.0)
    ref = SpringEvaluator(cfgs, PARAMS).quantities(with_theta(PARAMS, truth))
    cal = calibrate(cfgs, ref, PARAMS, method=method)
    assert set(cal.theta) == {"k_internal_min", "k_internal_max"}      # A is never fitted
    got = [cal.theta[k] for k in ("k_internal_min", "k_internal_max")]
    assert cal.success
    assert np.allclose(got, truth, rtol=1e-4), got


def test_profile_factors_closed_forms():
    """cost = 1/2 |J d|^2 + c0: with J diagonal the profile of parameter i rises by 1 % of
    c0 at d_i = sqrt(0.02 c0) / J_ii; a direction J does not see gives inf; correlated
    columns widen the profile (the other parameter re-fitted) beyond the conditional width."""
    from comparisons.bound.calibrate import profile_factors
    f = profile_factors(np.diag([2.0, 4.0]), 3.0)
    assert f == pytest.approx(np.exp(np.sqrt(0.02 * 3.0) / np.array([2.0, 4.0])), rel=1e-12)
    f = profile_factors([[1.0, 0.0], [1.0, 0.0]], 1.0)
    assert f[0] == pytest.approx(np.exp(np.sqrt(0.02) / np.sqrt(2))) and np.isinf(f[1])
    J = np.array([[1.0, 0.9], [0.9, 1.0]])
    cond = np.exp(np.sqrt(0.02 / (J.T @ J)[0, 0]))
    assert profile_factors(J, 1.0)[0] > cond * 2
    # a flat direction so flat that the factor overflows: inf, never a float error
    assert np.isinf(profile_factors([[1.0, 1e-200], [1.0, 0.0]], 1.0)[1])


def test_calibration_record_is_json_safe_when_a_parameter_is_unbounded():
    """An unbounded profile is None (compare.json has no infinity) and counts as undetermined."""
    import json
    from comparisons.bound.calibrate import Calibration
    c = Calibration(theta={}, cost=1.0, nfev=1, success=True, message="",
                    profile_factor={"k_internal_min": None, "k_internal_max": 1.1})
    assert c.undetermined() == ["k_internal_min"]
    json.dumps({"p": c.profile_factor}, allow_nan=False)


def test_calibration_stops_at_the_membrane_floor():
    """A reference whose k_internal_min lies below k_membrane: the fit ends on the floor
    k_internal_min = k_membrane (paper Fig. 2e), names it ``at_floor`` and does not count it
    as undetermined."""
    cfgs = [c for c in envelope() if c.family in ("one_neighbour", "random7")][:4]
    km = PARAMS.module.k_membrane
    ref = SpringEvaluator(cfgs, PARAMS).quantities(with_theta(PARAMS, (0.4 * km, 7.0)))
    cal = calibrate(cfgs, ref, PARAMS)
    assert cal.success and cal.at_floor == ("k_internal_min",)
    assert cal.theta["k_internal_min"] == pytest.approx(km, rel=1e-4)
    assert "k_internal_min" not in cal.undetermined()
    assert cal.cost > 1e-6                   # the truth is out of reach: a real residual


def test_evaluator_state_is_a_function_of_the_parameters():
    """Each evaluation is cold with a fresh workspace: the same parameters give identical
    quantities whatever was evaluated before (random7_4 is bistable at these stiffnesses:
    a kept workspace returned its two minima in turn)."""
    c = [c for c in envelope() if c.id == "random7_4"]
    p1 = with_theta(PARAMS.replace(module={"k_membrane": 1.1623}), (7.2, 16.75))
    p2 = with_theta(p1, (1.43, 27.55))
    ev = SpringEvaluator(c, p1)
    first = ev.quantities(p1, fitted_only=True)[0]
    ev.quantities(p2, fitted_only=True)
    again = ev.quantities(p1, fitted_only=True)[0]
    for q in first:
        np.testing.assert_array_equal(first[q], again[q], err_msg=q)
    other = ev.other_states(p1)["random7_4"]["others"]       # the second minimum is seen
    assert any(not o["same_energy"] and o["max_spring_change_mm"] > 1.0 for o in other)
    assert min(o["energy"] for o in other) > ev.energy[0]    # the cold state is the lower


def test_cold_solve_equals_the_quasi_static_ramp_of_the_levels():
    """The evaluator's state (cold, fresh workspace) is the one the FEM's own load path
    reaches: a 10-step ramp of the levels from the rest state, each step warm, ends in the
    same state on the bistable random7_4 (SpringEvaluator docstring: 2e-8 mm)."""
    from spring_model.solvers import FastSolver
    from spring_model.equilibrium import solve_equilibrium
    from comparisons.bound.calibrate import EVAL_GTOL
    c = [c for c in envelope() if c.id == "random7_4"]
    p = with_theta(PARAMS.replace(module={"k_membrane": 1.1623}), (7.2, 16.75))
    ev = SpringEvaluator(c, p)
    ev.quantities(p)
    net, lv = ev.nets[0], np.array(c[0].levels)
    tight = p.replace(solver={"gtol": EVAL_GTOL})
    ws, x = FastSolver(net), None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)      # out-of-regime low levels
        for t in np.linspace(0, 1, 11)[1:]:
            x = solve_equilibrium(net, t * lv, tight, x0=x, workspace=ws).x
    assert np.abs(x - ev.x[0]).max() < 1e-6


def test_fem_stretch_takes_edge_j_from_arcs_j_and_j_plus_1():
    """Eq. (1) on FEM forces, by hand: on a regular hexagon (node j at 60 j deg) a hoop force
    2 N on arc 1 only gives edge tensions T0 = (h0 + h1)/2 = 1 and T1 = (h1 + h2)/2 = 1 N.
    With sigma = (5/6, 1/2, 1/6), CCW edges j..j+2 along u_j, CW edges j-1..j-3 along v_j:
    node 0: 4/3 u; 1: 5/6 (u + v); 2: 4/3 v; 3: (1/2 + 1/6) v; 4: 1/6 (u + v); 5: 2/3 u.
    |u + v| = 1 at a hexagon's node (u, v 120 deg apart)."""
    from comparisons.bound.quantities import fem_output, fem_stretch
    a = np.radians(60.0 * np.arange(6))
    P = 25.0 * np.stack([np.cos(a), np.sin(a)], axis=-1)[None]
    u = np.stack([np.cos(a + 2 * np.pi / 3), np.sin(a + 2 * np.pi / 3)], axis=-1)
    v = np.stack([np.cos(a - 2 * np.pi / 3), np.sin(a - 2 * np.pi / 3)], axis=-1)
    hoop = np.array([[0.0, 2.0, 0.0, 0.0, 0.0, 0.0]])
    ccw = np.array([4 / 3, 5 / 6, 0.0, 0.0, 1 / 6, 2 / 3])
    cw = np.array([0.0, 5 / 6, 4 / 3, 2 / 3, 1 / 6, 0.0])
    np.testing.assert_allclose(fem_stretch(hoop, P, "linear")[0],
                               ccw[:, None] * u + cw[:, None] * v, atol=1e-13)
    # |stretch| + A max(q, 0), A = 0.5: compression counts, a patch in tension does not
    sp = default_params().replace(sensor={"A": 0.5, "weighting": "linear"}).sensor
    q = np.array([[1.0, -1.0, 0.0, 2.0, 0.0, 0.0]])
    np.testing.assert_allclose(fem_output(hoop, q, P, sp)[0],
                               [4 / 3 + 0.5, 5 / 6, 4 / 3, 2 / 3 + 1.0, 1 / 6, 2 / 3],
                               rtol=1e-13)
