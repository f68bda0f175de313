"""The consensus record: typed fields, and to_json() writing what they hold."""
import dataclasses
import json

import pytest

from spring_model import default_params
from studies import consensus

P = default_params()


@pytest.fixture(scope="module")
def experiment():
    return consensus.run_experiment(P, cols=5, rows=4, max_iterations=300, alphas=(0.001, 0.02),
                                    noise_levels=(0.3,), stuck_counts=(2,),
                                    sweep_max_iterations=80)


def test_to_json_carries_the_typed_fields(experiment):
    rec = experiment.record
    assert isinstance(rec, consensus.ConsensusRecord)
    d = json.loads(experiment.to_json())
    assert list(d) == [f.name for f in dataclasses.fields(rec)]
    assert d["eps_star"] == rec.eps_star
    for law, s in rec.laws.items():
        assert d[law]["iterations"] == s.iterations
        assert d[law]["history"]["disagreement"] == s.history.disagreement
        assert d[law]["claims"]["straightens"]["value"] is s.claims.straightens.value
    assert "acts_faster_than_communication" not in d["communication"]["claims"]
    fast = rec.proprioceptive.claims.acts_faster_than_communication
    assert d["proprioceptive"]["claims"]["acts_faster_than_communication"]["value"] is fast.value
    assert d["claims"]["proprioceptive_acts_faster"] is rec.claims.proprioceptive_acts_faster
    sw = rec.alpha_sweep
    assert d["alpha_sweep"]["alphas"] == sw.alphas == [0.001, 0.02]
    row = sw.proprioceptive.runs[-1]
    assert d["alpha_sweep"]["proprioceptive"]["runs"][-1]["observed_local_rate"] == \
        row.observed_local_rate
    assert d["alpha_sweep"]["communication"]["spectrum"]["alpha_crit"] == \
        sw.communication.spectrum.alpha_crit
    mc = sw.magnitude_mode_check
    assert d["alpha_sweep"]["magnitude_mode_check"]["all_agree"] is mc.all_agree
    rb = rec.robustness
    assert d["robustness"]["stuck_modules"] == rb.stuck_modules
    assert d["robustness"]["communication"]["runs"][0]["final_bend"] == \
        rb.communication.runs[0].final_bend


def test_parts_not_run_are_absent():
    exp = consensus.run_experiment(P, cols=5, rows=4, max_iterations=300, sweep=False,
                                   robustness=False)
    assert exp.record.alpha_sweep is None and exp.record.robustness is None
    d = json.loads(exp.to_json())
    assert "alpha_sweep" not in d and "robustness" not in d
    assert d["communication"]["final_bend"] == exp.record.communication.final_bend
