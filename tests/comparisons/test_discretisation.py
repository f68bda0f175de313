"""The FEM discretisation check: observed order and Richardson error from h, h/2, h/4, and how compare
embeds the committed study (closed forms on constructed solutions)."""
import json

import numpy as np
import pytest

from comparisons.bound import compare as cmp
from comparisons.bound.discretisation import order_and_error
from comparisons.bound.fem_sweep import code_version


def test_richardson_recovers_a_known_order_and_error():
    rng = np.random.default_rng(3)
    exact = rng.normal(size=(2, 6))
    C = rng.normal(size=(2, 6))
    h = 1.0
    for p in (1.0, 2.0, 1.5):
        q = [exact + C * (h / r) ** p for r in (1, 2, 4)]
        r = order_and_error(*q)
        assert r["observed_order"] == pytest.approx(p, rel=1e-9)
        assert r["error_at_h"] == pytest.approx(np.abs(C * h ** p).max(), rel=1e-9)
        assert r["error_at_h2"] == pytest.approx(np.abs(C * (h / 2) ** p).max(), rel=1e-9)
        assert r["asymptotic"]


def test_vectors_use_the_length_of_the_difference():
    exact = np.zeros((1, 6, 2))
    C = np.ones((1, 6, 2))                      # |C| = sqrt(2) per entry
    q = [exact + C * (1 / r) ** 2 for r in (1, 2, 4)]
    r = order_and_error(*q)
    assert r["observed_order"] == pytest.approx(2.0)
    assert r["error_at_h"] == pytest.approx(np.sqrt(2.0))


def test_no_estimate_where_differences_do_not_shrink():
    a = np.array([[1.0, 2.0]])
    r = order_and_error(a, a + 0.1, a + 0.3)        # the second difference is larger
    assert r["error_at_h"] is None and not r["asymptotic"] and "do not shrink" in r["note"]
    z = order_and_error(a, a, a)
    assert z["error_at_h"] == 0.0


def test_compare_embeds_only_a_current_study(tmp_path):
    withheld = {"radius": {"max": 1.0}, "output": {"max": 10.0}}
    f = tmp_path / "d.json"
    assert cmp.embedded_discretisation(1.0, withheld, f)["status"] == "not run"
    rec = {"code_version": "old", "h": 1.0, "configuration": {"id": "x"},
           "quantities": {"radius": {"error_at_h": 0.1}, "output": {"error_at_h": 3.0}}}
    f.write_text(json.dumps(rec))
    assert cmp.embedded_discretisation(1.0, withheld, f)["status"].startswith("stale")
    rec["code_version"] = code_version()
    f.write_text(json.dumps(rec))
    assert "this run uses 1.5" in cmp.embedded_discretisation(1.5, withheld, f)["status"]
    e = cmp.embedded_discretisation(1.0, withheld, f)
    assert e["status"] == "embedded"
    assert e["quantities"]["radius"]["below_fifth"] is True            # 0.1 < 1 / 5
    assert e["quantities"]["output"]["below_fifth"] is False           # 3 > 10 / 5
    assert e["quantities"]["output"]["ratio_to_bound"] == pytest.approx(0.3)
    assert e["all_below_fifth"] is False
    # a study from 2 h: the error at its middle mesh is this run's
    rec["h"] = 2.0
    rec["quantities"] = {"radius": {"error_at_h": 0.5, "error_at_h2": 0.1},
                         "output": {"error_at_h": 9.0, "error_at_h2": 1.0}}
    f.write_text(json.dumps(rec))
    e = cmp.embedded_discretisation(1.0, withheld, f)
    assert e["status"] == "embedded" and e["error_at_bound_h"]["key"] == "error_at_h2"
    assert e["quantities"]["output"]["ratio_to_bound"] == pytest.approx(0.1)
    assert e["all_below_fifth"] is True
