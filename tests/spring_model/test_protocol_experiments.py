"""The built-in experiment protocols beyond validation7: rotate7 drives each ring module in
turn, revisit7 reaches one level from above and from below."""
import numpy as np
import pytest

from spring_model import default_params
from spring_model.actuation import simulate
from spring_model.network import network_for
from spring_model.protocol import (check_protocol, load_protocol, protocol_to_toml,
                                   validation7)


@pytest.mark.parametrize("name", ["rotate7", "revisit7"])
def test_builtin_loads_checks_and_round_trips(name, tmp_path):
    p = load_protocol(name)
    assert p.name == name
    layout = check_protocol(p)
    assert layout.n_modules == 7 and p.sleeve and p.listener == 0
    f = tmp_path / "p.toml"
    f.write_text(protocol_to_toml(p))
    assert load_protocol(f) == p
    assert load_protocol("validation7") == validation7()        # unchanged


def _levels(p):
    params = default_params()
    layout = check_protocol(p)
    s0 = p.levels(layout, params)
    net = network_for(layout, params, s0, sleeve=p.sleeve)
    log = simulate(net, params, s0, p.schedule(layout.n_modules), p.duration_s)
    return log.time, log.levels


def test_rotate7_drives_each_ring_module_in_turn():
    p = load_protocol("rotate7")
    t, lv = _levels(p)
    start = lv[0]
    np.testing.assert_allclose(start, 0.5, atol=0.01)
    for k in range(1, 7):
        t0 = 34.0 + 24.0 * (k - 1)
        at = {dt: int(np.searchsorted(t, t0 + dt)) for dt in (7.9, 15.9, 23.9)}
        assert lv[at[7.9], k] == pytest.approx(1.0, abs=0.01)     # up
        assert lv[at[15.9], k] == pytest.approx(0.0, abs=0.01)    # down
        assert lv[at[23.9], k] == pytest.approx(start[k], abs=0.01)   # back
        others = [j for j in range(7) if j != k]
        np.testing.assert_allclose(lv[at[7.9], others], start[others], atol=0.01)
        np.testing.assert_allclose(lv[at[15.9], others], start[others], atol=0.01)
    assert lv[:, 0] == pytest.approx(np.full(len(t), start[0]), abs=0.01)   # the listener


def test_revisit7_reaches_half_from_above_and_from_below():
    t, lv = _levels(load_protocol("revisit7"))
    s = lv[:, 1]
    for t_end, before in ((43.9, 1.0), (53.9, 0.5), (63.9, 0.0), (73.9, 0.5), (83.9, 1.0),
                          (95.9, 0.5)):
        assert s[int(np.searchsorted(t, t_end))] == pytest.approx(before, abs=0.01)
    from_above = s[int(np.searchsorted(t, 53.9))]
    from_below = s[int(np.searchsorted(t, 73.9))]
    assert from_above == pytest.approx(from_below, abs=0.01)
    assert s[int(np.searchsorted(t, 45.0))] > 0.6 and s[int(np.searchsorted(t, 65.0))] < 0.4
