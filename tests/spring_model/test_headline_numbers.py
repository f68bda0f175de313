"""The README's headline figures, pinned: validation +2.48 / -1.02 (listener average,
linear / vector, A = 1.3) and consensus on the bent 209 sheet in 942 (communication) and 48
(proprioceptive) iterations, bend -> -0.51 / +0.10 deg."""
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
    assert (c["iterations"], p["iterations"]) == (942, 48)
    assert c["final_bend"] == pytest.approx(-0.514, abs=0.005)
    assert p["final_bend"] == pytest.approx(0.095, abs=0.005)   # README: +0.10
    assert c["initial_bend"] == pytest.approx(-54.3, abs=0.05)
    assert (c["iterations_to_half_disagreement"], p["iterations_to_half_disagreement"]) == (145, 5)
    assert c["steps_out_of_regime"] == 0 and p["steps_out_of_regime"] == 0
