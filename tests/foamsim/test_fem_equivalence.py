"""The old-vs-new FEM check: equal records pass, a difference beyond the tolerance or a
missing configuration fails, and the tolerance is max(1e-6 relative, 1 % of the estimate)."""
import copy

from foamsim.fem_equivalence import compare, tolerances


def _rec(strain=0.3, force=2.0):
    return {"seconds": 1.0, "newton_iterations": 10, "modules": [
        {"id": 0, "module_contact_force": force, "sleeve_contact_force": 0.0,
         "sensors": [{"index": j, "membrane_strain": strain + 0.01 * j,
                      "contact_force": force / 6} for j in range(6)]}]}


FLOORS = {"membrane_strain": 1e-5, "contact_force": 1e-3}


def test_equal_records_pass_and_timing_is_ignored():
    a = {"c1@h1": _rec()}
    b = copy.deepcopy(a)
    b["c1@h1"]["seconds"] = 99.0
    r = compare(a, b, FLOORS)
    assert not r["problems"] and r["rows"]["c1@h1"]["worst_share_of_tolerance"] == 0.0


def test_difference_beyond_the_floor_fails_and_within_passes():
    a = {"c1@h1": _rec()}
    inside = {"c1@h1": _rec(strain=0.3 + 0.9e-5)}        # < 1 % of the estimate
    outside = {"c1@h1": _rec(strain=0.3 + 1.1e-5)}
    assert not compare(a, inside, FLOORS)["problems"]
    bad = compare(a, outside, FLOORS)
    assert len(bad["problems"]) == 1 and "membrane_strain" in bad["problems"][0]


def test_relative_tolerance_governs_large_values():
    a = {"c@h1": _rec(force=5000.0)}                     # 1e-6 * 5000 = 5e-3 > 1e-3 floor
    assert not compare(a, {"c@h1": _rec(force=5000.0 + 4e-3)}, FLOORS)["problems"]
    assert compare(a, {"c@h1": _rec(force=5000.0 + 6e-3)}, FLOORS)["problems"]


def test_missing_configuration_fails():
    r = compare({"c1@h1": _rec(), "c2@h1": _rec()}, {"c1@h1": _rec()}, FLOORS)
    assert r["problems"] == ["c2@h1: missing in new cache"]


def test_floors_come_from_the_committed_estimate():
    f = tolerances()
    assert 0 < f["membrane_strain"] < 1e-3 and 0 < f["contact_force"] < 1.0
