"""``foamsim validate``: the record's structure, criteria consistent with their numbers, the
A sweep equal to direct evaluation, and the command's outputs."""
import dataclasses
import json

import numpy as np
import pytest

from spring_model import default_params, sensor_readings
from spring_model.errors import InputError
from spring_model.events import event_excess
from spring_model.protocol import Protocol, protocol_to_toml, run_protocol, validation7
from studies import validation

P = default_params()


@pytest.fixture(scope="module")
def record():
    return validation.run_validation(P).record


def test_record_has_the_documented_keys(record):
    v = record.variants
    assert P.sensor.compression == "magnitude"                    # the default reading
    assert set(v.by_weighting) == {"linear", "unweighted", "local"}
    assert set(v.other_compressions) == {"vector", "squeeze"}
    assert set(v.to_dict()) == {"linear", "unweighted", "local", "compression_vector",
                                "compression_squeeze"}
    for rec in [*v.by_weighting.values(), *v.other_compressions["vector"].values(),
                *v.other_compressions["squeeze"].values()]:
        assert isinstance(rec, validation.Variant)
        assert len(rec.per_sensor.inflate_excess) == 6
    assert record.A_sweep.A[0] == 0.0 and record.A_sweep.A[-1] == 3.0
    assert len(record.A_sweep.A) == 31
    c = record.paper_ratio_comparison
    assert c.paper_simulator.ratio == pytest.approx(-33 / 12.7)
    assert c.paper_hardware.ratio == pytest.approx(-8 / 18)
    tr = record.listener_trace
    assert len(tr.time) == 701 and np.shape(tr.output) == (701, 6)
    assert record.facing_sensor == 0 and record.active_module == 1


def test_to_json_carries_the_typed_fields(record):
    """The JSON text holds what the typed record's attributes hold, keys in field order."""
    res = validation.ValidationResult(record=record, traces={}, levels=None, x=None,
                                      network=None, params=P)
    d = json.loads(res.to_json())
    assert list(d) == [f.name for f in dataclasses.fields(record)]
    assert d["facing_sensor"] == record.facing_sensor
    o = record.paper_ratio_comparison.ours_default_variant
    assert d["paper_ratio_comparison"]["ours_default_variant"]["ratio"] == o.ratio
    lin = record.variants.by_weighting["linear"]
    assert d["variants"]["linear"]["numbers"]["worst_other_over_facing"] == \
        lin.numbers.worst_other_over_facing
    assert d["variants"]["linear"]["fit"]["inflate"]["slope"] == lin.fit.inflate.slope
    vec = record.variants.get("unweighted", "vector")
    assert d["variants"]["compression_vector"]["unweighted"]["deflate_excess"] == \
        vec.deflate_excess
    sw = record.A_sweep
    assert d["A_sweep"]["compression_vector"]["local"]["all_criteria"] == \
        sw.tables["vector"]["local"].all_criteria
    assert d["A_sweep"][sw.default_compression]["linear"]["inflate_excess"] == \
        sw.tables[sw.default_compression]["linear"].inflate_excess
    assert list(d["A_sweep"]) == ["A", "magnitude", "compression_vector",
                                  "compression_squeeze", "default_compression"]
    assert d["events"]["inflate"]["time_s"] == record.events["inflate"].time_s
    assert d["simulation"]["steps"] == record.simulation.steps == 701


def test_criteria_follow_from_their_numbers(record):
    for w in ("linear", "unweighted", "local"):
        for v in (record.variants.by_weighting[w], record.variants.get(w, "vector")):
            n = v.numbers
            inf = np.array(v.per_sensor.inflate_excess)
            assert v.average_up_during_inflation == (v.inflate_excess > 0)
            assert v.average_down_after_deflation == (v.deflate_excess < 0)
            assert v.facing_sensor_rises == (inf[0] > 0)
            assert v.others_flat_or_fall == bool((inf[1:] < 0.1 * inf[0]).all())
            assert n.facing_sensor_inflate_excess == inf[0]
            # the average's excess is the mean of the sensors' (the metric is linear)
            assert v.inflate_excess == pytest.approx(inf.mean(), abs=1e-10)


def test_A_sweep_equals_direct_evaluation(record):
    proto = validation7()
    A = 0.7
    k = record.A_sweep.A.index(A)
    pa = P.replace(sensor={"A": A, "weighting": "unweighted", "compression": "vector"})
    net, s0, log = run_protocol(proto, P)
    out = np.array([sensor_readings(x, net, lv, pa).output[0] for x, lv in zip(log.x, log.levels)])
    e = event_excess(log.time, out.mean(axis=1), 34.0, 48.0)
    swept = record.A_sweep.tables["vector"]["unweighted"].inflate_excess[k]
    assert swept == pytest.approx(float(e.excess), rel=1e-10, abs=1e-10)


def test_validate_command_writes_json_and_figures(tmp_path):
    from foamsim.cli import main
    out = tmp_path / "val"
    assert main(["validate", "--out", str(out)]) == 0
    r = json.loads((out / "validation.json").read_text())
    assert "variants" in r and "_traces" not in r
    for f in ("fig4b_listener.png", "validation_variants.png", "validation_A_sweep.png",
              "listener_traces.csv", "render_cluster.png"):
        assert (out / f).stat().st_size > 0


def test_protocol_without_events_is_refused(tmp_path):
    p = Protocol(name="noev", layout="hex7", sleeve=True, duration_s=3.0,
                 commands=((1.0, 1, 1.0),), initial_levels=0.5)
    f = tmp_path / "p.toml"
    f.write_text(protocol_to_toml(p))
    with pytest.raises(InputError, match="no event named 'inflate'"):
        validation.check_validation_protocol(p)
    from foamsim.cli import main
    assert main(["validate", "--out", str(tmp_path / "o"), "--protocol", str(f)]) == 2
    assert not (tmp_path / "o").exists()


def test_claims_on_constructed_traces():
    """evaluate() on hand-made traces whose verdicts are known: the facing sensor steps +4 at
    the inflation event and -6 at deflation (ending 2 below rest), the others +0.2 then -0.5."""
    from types import SimpleNamespace as NS

    from studies.validation import evaluate
    t = np.arange(0, 70.01, 0.1)
    inf, dfl = NS(time_s=34.0, window_end_s=48.0), NS(time_s=48.0, window_end_s=62.0)
    out = np.full((len(t), 6), 10.0)
    up, down = (t > 34) & (t <= 48), t > 48
    out[up, 0] += 4.0
    out[down, 0] -= 2.0
    out[up, 1:] += 0.2
    out[down, 1:] -= 0.5
    r = evaluate(t, out, inf, dfl, facing=0)
    assert r.per_sensor.inflate_excess[0] == pytest.approx(4.0)
    assert r.per_sensor.deflate_excess[0] == pytest.approx(-6.0)
    assert r.numbers.facing_sensor_end_minus_rest == pytest.approx(-2.0)
    assert r.numbers.worst_other_over_facing == pytest.approx(0.05)
    assert r.inflate_excess == pytest.approx((4.0 + 5 * 0.2) / 6)
    assert r.deflate_excess == pytest.approx((-6.0 + 5 * -0.7) / 6)
    assert r.all_criteria and r.facing_sensor_up_then_down
    # a neighbour that rises by 0.5 (12.5 % of the facing one) breaks "others flat or fall"
    out[up, 2] += 0.3
    r = evaluate(t, out, inf, dfl, facing=0)
    assert not r.others_flat_or_fall and r.numbers.worst_other_sensor == 2
    # a facing sensor that ends above rest (the vector reading's deflated neighbour) fails (a)
    out[down, 0] += 3.0
    r = evaluate(t, out, inf, dfl, facing=0)
    assert r.facing_sensor_falls_after_deflation and not r.facing_sensor_ends_below_rest
    assert not r.facing_sensor_up_then_down
