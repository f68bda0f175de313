"""The README's headline figures, pinned: validation -1.14 / +2.24 (listener average,
linear / magnitude, A = 1.3) and consensus on the bent 209 sheet: 442 (communication) and 29
(proprioceptive) iterations to 1 % disagreement, 1151 / 56 to the 0.1 % stop, bend -> -0.0001 /
+0.0086 deg; Fig. 5c non-monotonic for the proprioceptive law only. Per-sensor event excesses of the listener
in every compression reading are pinned to 0.2 %, so a 2 % change in either term of Eq. (1)
fails here (scripts/mutation_check.py applies such changes to sensors.py and runs this file)."""
import numpy as np
import pytest

from studies.consensus import run_experiment
from spring_model.params import default_params
from studies.validation import run_validation

P = default_params()


def test_validation_headline():
    rec = run_validation(P).record
    o = rec.paper_ratio_comparison.ours_default_variant
    assert P.sensor.compression == "magnitude"
    assert round(o.inflate_excess, 2) == -1.14
    assert round(o.deflate_excess, 2) == 2.24
    v = rec.variants.by_weighting["linear"]
    m = P.sensor.compression
    assert v.per_sensor.inflate_excess == pytest.approx(PER_SENSOR[m][0], rel=2e-3)
    assert v.per_sensor.deflate_excess == pytest.approx(PER_SENSOR[m][1], rel=2e-3)
    assert v.average_at_rest == pytest.approx(REST[m], rel=2e-3)
    assert v.facing_sensor_up_then_down and v.others_flat_or_fall          # (a), (c)
    assert not v.average_up_during_inflation                              # (b) fails
    vec = rec.variants.get("linear", "vector")
    assert round(vec.inflate_excess, 2) == 2.48 and round(vec.deflate_excess, 2) == -1.02


# Listener (module 0, facing sensor 0) per-sensor excesses, linear weighting, A = 1.3:
# (inflation event, deflation event), and the listener's average over the first 5 s.
PER_SENSOR = {
    "vector": ([7.5375, 2.7439, 0.5446, 0.7832, 0.5446, 2.7439],
               [-0.6709, -1.8496, -0.3877, -0.9835, -0.3877, -1.8496]),
    "magnitude": ([15.4628, -8.6957, -1.9243, -1.0900, -1.9243, -8.6957],
                  [-24.4473, 14.2821, 3.4962, 2.3319, 3.4962, 14.2821]),
    "squeeze": ([4.0197, 1.1474, 0.2462, 0.4597, 0.2462, 1.1474],
                [-3.7001, 2.4217, 0.6835, 0.0891, 0.6835, 2.4217]),
}
REST = {"vector": 14.1787, "magnitude": 38.7552, "squeeze": 14.1787}


def test_per_sensor_excesses_in_every_reading():
    """One protocol run; every reading evaluated on the same trajectory (the mechanics does
    not depend on the [sensor] table)."""
    from spring_model.events import event_excess
    from spring_model.listener import listener_parts
    from spring_model.protocol import load_protocol, run_protocol
    protocol = load_protocol("validation7")
    net, _, log = run_protocol(protocol, P)
    st, cp = listener_parts(net, log, P, protocol.listener)
    ev = {e.name: e for e in protocol.events}
    for mode, (inf, dfl) in PER_SENSOR.items():
        out = st["linear"] + 1.3 * cp[mode]
        got = [event_excess(log.time, out, ev[n].time_s, ev[n].window_end_s).excess
               for n in ("inflate", "deflate")]
        assert got[0] == pytest.approx(inf, rel=2e-3, abs=2e-4), mode
        assert got[1] == pytest.approx(dfl, rel=2e-3, abs=2e-4), mode
        assert out[log.time <= 5 + 1e-9].mean() == pytest.approx(REST[mode], rel=2e-3), mode
        assert np.isfinite(out).all()


def test_consensus_headline():
    r = run_experiment(P, sweep=False, robustness=False).record
    c, p = r.communication, r.proprioceptive
    assert (c.iterations, p.iterations) == (1151, 56)
    to1 = [law.claims.reaches_consensus.iterations_to_threshold for law in (c, p)]
    assert to1 == [442, 29]
    assert c.final_bend == pytest.approx(-0.0001, abs=0.0005)
    assert p.final_bend == pytest.approx(0.0086, abs=0.0005)
    assert r.eps_star == pytest.approx(38.575, abs=0.01)
    nm = [law.claims.change_in_average_strain_non_monotonic for law in (c, p)]
    assert nm[0].value is False and nm[1].value is True
    assert nm[1].sign_change and nm[1].largest_peak > 1e4 * nm[1].noise
    assert c.initial_bend == pytest.approx(-54.3, abs=0.05)
    assert (c.iterations_to_half_disagreement, p.iterations_to_half_disagreement) == (54, 2)
    assert c.steps_out_of_regime == 0 and p.steps_out_of_regime == 0
