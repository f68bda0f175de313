"""The paper-check study's pieces: every reading from one pass agrees with sensor_readings,
and the statements' verdicts on constructed traces whose answers are known."""
import numpy as np
import pytest

from spring_model import load_params, parse_layout, solve_equilibrium
from spring_model.network import network_for
from studies.paper_check import A_GRID, sample_space, score_traces
from spring_model.params import COMPRESSIONS, WEIGHTINGS
from spring_model.protocol import load_protocol
from spring_model.sensors import sensor_parts, sensor_readings


def test_sensor_parts_equal_sensor_readings_for_every_reading():
    params = load_params(None)
    lay = parse_layout("hex7")
    net = network_for(lay, params, np.full(7, 0.5), sleeve=True)
    s = np.array([0.5, 1.0, 0.2, 0.5, 0.5, 0.7, 0.5])
    x = solve_equilibrium(net, s, params).x
    st, cp = sensor_parts(x, net, s, params)
    for w in WEIGHTINGS:
        for c in COMPRESSIONS:
            p = params.replace(sensor={"weighting": w, "compression": c, "A": 1.7})
            out = sensor_readings(x, net, s, p).output
            assert np.allclose(st[w] + 1.7 * cp[c], out, rtol=1e-12, atol=1e-12), (w, c)


def _events():
    ev = {e.name: e for e in load_protocol("validation7").events}
    return ev["inflate"], ev["deflate"]


def test_statements_on_a_constructed_trace():
    """Facing sensor (0): +1 after the inflation event, then -1.6 after deflation (so
    its deflation excess is -2.6, ending 1.6 below rest); others flat. Then (a), (b), (c) hold
    and the average's ratio is -2.6 exactly, so (d) holds too; with the facing step
    reversed, (a) and (c) fail."""
    inf, dfl = _events()
    t = np.round(np.arange(0, 70.0001, 0.1), 10)
    comp = np.zeros((len(t), 6))
    comp[t > inf.time_s, 0] = 1.0
    comp[t > dfl.time_s, 0] = -1.6
    stretch = np.full((len(t), 6), 5.0)
    sc = score_traces(t, stretch, comp, A_GRID, inf, dfl, facing=0)
    k = A_GRID.index(1.0)
    assert sc["facing_inflate"][k] == pytest.approx(1.0, abs=0.05)
    assert sc["ratio"][k] == pytest.approx(-2.6, rel=0.03)
    assert sc["a"][k] and sc["b"][k] and sc["c"][k] and sc["d"][k]
    assert not sc["a"][0] and not sc["b"][0]          # A = 0: nothing moves
    sc = score_traces(t, stretch, -comp, A_GRID, inf, dfl, facing=0)
    assert not sc["a"][k] and not sc["c"][k] and not sc["b"][k]


def test_others_rule_and_end_below_rest():
    inf, dfl = _events()
    t = np.round(np.arange(0, 70.0001, 0.1), 10)
    comp = np.zeros((len(t), 6))
    comp[t > inf.time_s, 0] = 1.0
    comp[t > dfl.time_s, 0] = 0.5            # falls after deflation but stays above rest
    comp[t > inf.time_s, 2] = 0.2            # another sensor rises 20 % of the facing one
    sc = score_traces(t, np.zeros_like(comp), comp, A_GRID, inf, dfl, facing=0)
    k = A_GRID.index(1.0)
    assert sc["facing_deflate"][k] < 0 and sc["facing_end_minus_rest"][k] > 0
    assert not sc["a"][k]
    assert sc["worst_other_over_facing"][k] == pytest.approx(0.2, rel=0.05)
    assert not sc["c"][k]


def test_design_is_seeded_and_keeps_k_membrane_below_k_internal():
    a, b = sample_space(50, seed=3), sample_space(50, seed=3)
    assert a == b and a != sample_space(50, seed=4)
    assert all(p["k_internal_min_over_k_membrane"] > 1 for p in a)


def test_protocol_without_sensor_pass_gives_the_same_trajectory():
    """paper-check simulates with sensors=False and evaluates every reading itself: the
    mechanics must be the same trajectory, bit for bit."""
    from spring_model.protocol import run_protocol
    pr = load_protocol("validation7")
    _, _, a = run_protocol(pr, load_params(None))
    _, _, b = run_protocol(pr, load_params(None), sensors=False)
    assert b.output is None and b.membrane_strain is None
    assert np.array_equal(a.x, b.x) and np.array_equal(a.levels, b.levels)
