"""Issue 5 groundwork: envelope and split, metrics, calibration against a known reference."""
import numpy as np
import pytest

from comparisons.bound.calibrate import SpringEvaluator, calibrate, with_theta
from comparisons.bound.configs import FAMILIES, envelope, split
from comparisons.bound.metrics import error_stats, stats_by_class
from comparisons.bound.quantities import spring_quantities
from spring_model.layout import hex7
from spring_model.network import network_for
from spring_model.params import default_params
from spring_model.solvers import solve_equilibrium

PARAMS = default_params()


def test_envelope_families_and_split_never_overlap():
    cfgs = envelope()
    assert len(cfgs) >= 30
    assert {c.family for c in cfgs} == set(FAMILIES)
    assert len({c.id for c in cfgs}) == len(cfgs)
    sp = split(cfgs)
    assert len(sp.withheld) >= 10
    assert not set(sp.withheld) & set(sp.calibration)
    assert set(sp.withheld) | set(sp.calibration) == {c.id for c in cfgs}
    assert split(cfgs) == sp                                   # seeded, reproducible
    by_id = {c.id: c for c in cfgs}
    # whole levels are withheld: no calibration uniform case at a withheld level
    for lv in sp.rule["withheld_uniform_levels"]:
        assert not [i for i in sp.calibration if by_id[i].family == "uniform"
                    and abs(by_id[i].levels[0] - lv) < 1e-9]
    assert all(by_id[i].family != "bent_sheet" for i in sp.calibration)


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


def test_calibration_recovers_known_parameters_from_a_spring_reference():
    cfgs = [c for c in envelope() if c.family in ("one_neighbour", "random7")][:6]
    truth = (2.5, 7.0, 0.9, 1.7)
    ref = SpringEvaluator(cfgs, PARAMS).quantities(with_theta(PARAMS, truth), scale=truth[3])
    cal = calibrate(cfgs, ref, PARAMS)
    got = [cal.theta[k] for k in ("k_internal_min", "k_internal_max", "A", "scale")]
    assert cal.success
    assert np.allclose(got, truth, rtol=1e-4), got
