"""Test bed (b) of docs/diagnosis.md: FEM-driven logs. The level trajectory is simulate's, the FEM states
share compare's cache entries, unsupported protocols are refused, the interpolation is
exact at the FEM states, and the refit truth recovers a spring-model trace it was given.
The FEM itself is not run here (the states take ~20 min); a synthetic path stands in."""
from dataclasses import asdict, replace

import numpy as np
import pytest

from comparisons import fem_driven as fd
from comparisons.bound.configs import envelope
from comparisons.refit import with_params
from comparisons.surrogate import SurrogateSpec, check_spec, leak_hook, make_surrogate
from spring_model.actuation import simulate
from spring_model.errors import InputError
from spring_model.network import network_for
from spring_model.params import load_params
from spring_model.protocol import check_protocol, load_protocol

PARAMS = load_params(None)
PROTOCOL = load_protocol("validation7")
CHANNELS = tuple((0, j) for j in (0, 1, 2, 3, 5))


def _spring_log(hook=None):
    lay = check_protocol(PROTOCOL)
    s0 = PROTOCOL.levels(lay, PARAMS)
    net = network_for(lay, PARAMS, s0, sleeve=True)
    return simulate(net, PARAMS, s0, PROTOCOL.schedule(7), PROTOCOL.duration_s,
                    level_hook=hook)


def test_level_trajectory_is_simulates_with_and_without_a_leak():
    log = _spring_log()
    t, lv = fd.level_trajectory(PROTOCOL, PARAMS)
    np.testing.assert_array_equal(t, log.time)
    np.testing.assert_array_equal(lv, log.levels)
    mk = lambda: leak_hook(PROTOCOL.commands, 1, 0.01, 1.0, PARAMS.actuation.dt)
    log = _spring_log(mk())
    t, lv = fd.level_trajectory(PROTOCOL, PARAMS, mk())
    np.testing.assert_array_equal(lv, log.levels)
    assert lv[np.searchsorted(t, 47.9), 1] < 0.95     # the leak lowered the held level


def test_fem_states_share_compares_cache_entries():
    env = {c.id: c for c in envelope()}
    pairs = fd.path_configs(1)
    assert [s for s, _ in pairs] == list(fd.ACTIVE_GRID)
    shared = [c for _, c in pairs if c.id in env]
    assert len(shared) == 5               # 0, 0.25, 0.5 (uniform), 0.75, 1
    for c in shared:
        assert asdict(c) == asdict(env[c.id])
    for s, c in pairs:
        assert c.levels[1] == s and all(v == fd.IDLE_LEVEL for k, v in enumerate(c.levels)
                                        if k != 1)
        assert c.sleeve and c.rest_levels() == (fd.IDLE_LEVEL,) * 7


def test_unsupported_protocols_are_refused_by_name():
    assert fd.check_fem_protocol(PROTOCOL) == 1
    for bad, word in ((replace(PROTOCOL, sleeve=False), "sleeve"),
                      (replace(PROTOCOL, layout="sheet:3x3"), "hex7"),
                      (replace(PROTOCOL, initial_inflation_s=None, initial_levels=0.7),
                       "initial levels"),
                      (replace(PROTOCOL, commands=((34.0, 1, 1.0), (48.0, 2, 0.0))),
                       "one active module")):
        with pytest.raises(InputError, match=word):
            fd.check_fem_protocol(bad)
    with pytest.raises(InputError, match="one base"):
        check_spec(SurrogateSpec(fem_base=True, draw_params=True))


def test_interpolation_is_exact_at_the_states_and_checked_between():
    lv = np.array(fd.ACTIVE_GRID)
    outs = np.column_stack([1 + lv, 2 + lv ** 3])
    path = {"levels": lv, "outputs": outs, "active": 1}
    np.testing.assert_allclose(fd.fem_trace(path, lv), outs, rtol=0, atol=1e-14)
    chk = fd.interpolation_check(lv, outs)
    assert chk["levels_left_out"] == [0.125, 0.375, 0.625, 0.875]
    assert 1e-4 < chk["max_abs"] < 0.02   # linear column exact, the cubic one not
    lin = fd.interpolation_check(lv, outs[:, :1])
    assert lin["max_abs"] < 1e-12


def _fake_path(params):
    """The spring model's own outputs at the FEM states (a stand-in for the FEM)."""
    from spring_model.equilibrium import solve_equilibrium
    from spring_model.sensors import sensor_readings
    lay = check_protocol(PROTOCOL)
    s0 = PROTOCOL.levels(lay, params)
    net = network_for(lay, params, s0, sleeve=True)
    rows = []
    for s in fd.ACTIVE_GRID:
        lv = s0.copy()
        lv[1] = s
        res = solve_equilibrium(net, lv, params)
        out = sensor_readings(res.x, net, lv, params).output
        rows.append([out[m, j] for m, j in CHANNELS])
    return {"active": 1, "levels": np.array(fd.ACTIVE_GRID), "outputs": np.array(rows),
            "config_ids": [], "computed": [], "cached": [], "code_version": "test",
            "h": fd.H_MM, "interpolation": fd.interpolation_check(np.array(fd.ACTIVE_GRID),
                                                                  np.array(rows))}


def test_refit_truth_recovers_a_spring_trace_and_names_the_mismatch(monkeypatch):
    # a trace of the spring model with k_membrane x1.3: the refit takes it up (residual ~0)
    from comparisons.refit import parts_trace
    true = with_params(PARAMS, {"k_membrane": 1.3})
    t, S, C, _ = parts_trace(PROTOCOL, true, CHANNELS)
    out = S + true.sensor.A * C[true.sensor.compression]
    rest = t <= 5.0 + 1e-9
    y = 100.0 / out[rest].mean() * (out - out[rest].mean(axis=0))
    fit = fd.fem_mismatch(PROTOCOL, PARAMS, CHANNELS, y, t)
    assert fit["refit"]["compression"] == PARAMS.sensor.compression
    assert fit["refit"]["factors"]["k_membrane"] == pytest.approx(1.3, rel=0.05)
    assert fit["overall_rms_pct_of_R0"] < 0.05 * fit["trace_rms_pct_of_R0"]
    # a planted step on the facing sensor in the hold: named there
    y2 = y.copy()
    y2[(t >= 40.0) & (t < 48.0), 0] += 5.0
    fit2 = fd.fem_mismatch(PROTOCOL, PARAMS, CHANNELS, y2, t)
    assert fit2["sensor_classes"]["0_0"] == "facing"
    assert fit2["where"]["class"] == "facing" and fit2["where"]["window"] == "hold"


def test_fem_base_surrogate_builds_on_the_path(monkeypatch):
    path = _fake_path(PARAMS)
    monkeypatch.setattr(fd, "fem_path", lambda *a, **k: path)
    spec = SurrogateSpec(effects=("leak",), seed=4, noise=0.0, fem_base=True,
                         overrides=(("leak", "lambda_per_s", 0.01),))
    _, rec = make_surrogate(PROTOCOL, PARAMS, spec)
    assert rec["fem_base"]["active"] == 1 and rec["base_params"]["drawn"] is False
    assert set(rec["base_mismatch"]) >= {"where", "refit", "rms_pct_of_R0"}
    # the stand-in path is the spring model's own states: the refit leaves little
    assert rec["base_mismatch"]["overall_rms_pct_of_R0"] < 0.5
    # noise-free, effect-free: R / R0 - 1 is the path along the protocol's levels in % of
    # the output at rest (up to the per-trial factor, removed by the first sample)
    from comparisons.logs import parse_logs
    text, bare = make_surrogate(PROTOCOL, PARAMS, replace(spec, effects=(), overrides=()))
    logs = parse_logs(text, 7)
    t, lv = fd.level_trajectory(PROTOCOL, PARAMS)
    out = fd.fem_trace(path, lv[:, 1])
    o0 = out[t <= 5 + 1e-9].mean(axis=0)
    y = 100 / o0.mean() * (out - o0)
    for c, (m, j) in enumerate(CHANNELS):
        ch = logs.channel(0, m, j)
        np.testing.assert_allclose(ch.time, t)
        got = (ch.value / ch.value[0] - 1) * 100
        want = (1 + y[:, c] / 100) / (1 + y[0, c] / 100) * 100 - 100
        np.testing.assert_allclose(got, want, atol=1e-6)
    assert bare["fem_base"]["interpolation"]["max_abs"] >= 0.0
