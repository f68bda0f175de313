"""The README's headline figures, pinned: validation +2.48 / -1.02 (listener average,
linear / vector, A = 1.3) and consensus on the bent 209 sheet: 942 (communication) and 48
(proprioceptive) iterations to 1 % disagreement, 1411 / 97 to the 0.1 % stop, bend -> -0.051 /
+0.033 deg; Fig. 5c non-monotonic for the proprioceptive law only."""
import pytest

from spring_model.consensus import run_experiment
from spring_model.params import default_params
from spring_model.validation import run_validation

P = default_params()


def test_validation_headline():
    o = run_validation(P).record["paper_ratio_comparison"]["ours_default_variant"]
    assert round(o["inflate_excess"], 2) == 2.48
    assert round(o["deflate_excess"], 2) == -1.02


def test_consensus_headline():
    r = run_experiment(P, sweep=False, robustness=False).record
    c, p = r["communication"], r["proprioceptive"]
    assert (c["iterations"], p["iterations"]) == (1411, 97)
    to1 = [law["claims"]["reaches_consensus"]["iterations_to_threshold"] for law in (c, p)]
    assert to1 == [942, 48]
    assert c["final_bend"] == pytest.approx(-0.051, abs=0.002)
    assert p["final_bend"] == pytest.approx(0.033, abs=0.002)
    assert r["eps_star"] == pytest.approx(15.481, abs=0.005)
    nm = [law["claims"]["change_in_average_strain_non_monotonic"] for law in (c, p)]
    assert nm[0]["value"] is False and nm[1]["value"] is True
    assert nm[1]["sign_change"] and nm[1]["largest_peak"] > 1e4 * nm[1]["noise"]
    assert c["initial_bend"] == pytest.approx(-54.3, abs=0.05)
    assert (c["iterations_to_half_disagreement"], p["iterations_to_half_disagreement"]) == (145, 5)
    assert c["steps_out_of_regime"] == 0 and p["steps_out_of_regime"] == 0
