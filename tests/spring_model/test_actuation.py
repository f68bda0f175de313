import numpy as np
import pytest

from spring_model import layout as L
from spring_model.actuation import log_csv_text, make_schedule, read_schedule, simulate
from spring_model.errors import InputError
from spring_model.network import network_for
from spring_model.params import default_params
from spring_model.sensors import sensor_readings
from spring_model.equilibrium import solve_equilibrium

PARAMS = default_params()


def test_levels_move_at_the_rates_and_log_matches_static_solves():
    lay = L.hex7()
    s0 = np.full(7, 0.5)
    net = network_for(lay, PARAMS, s0, sleeve=True)
    sched = make_schedule([(1.0, 1, 1.0), (3.0, 1, 0.0)], 7)
    log = simulate(net, PARAMS, s0, sched, duration=10.0)
    dt = PARAMS.actuation.dt
    assert log.output.shape == (101, 7, 6) and np.allclose(np.diff(log.time), dt)
    rate = PARAMS.module.inflation_rate / (PARAMS.module.r_max - PARAMS.module.r_min)
    lv1 = log.levels[:, 1]
    assert np.allclose(np.diff(lv1)[10:15], rate * dt)            # inflating from t = 1 s
    assert lv1.max() <= 1.0 and lv1[-1] == pytest.approx(0.0)
    assert np.allclose(log.levels[:, 0], 0.5)
    # every logged step is the equilibrium at its levels
    k = 25
    res = solve_equilibrium(net, log.levels[k], PARAMS)
    assert np.allclose(sensor_readings(res.x, net, log.levels[k], PARAMS).output,
                       log.output[k], rtol=1e-6)


def test_log_csv_and_schedule_file(tmp_path):
    f = tmp_path / "s.csv"
    f.write_text("time_s,module,target_level\n0.5,*,0.2\n0.2,0,0.4\n")
    sched = read_schedule(f, 4)
    assert list(sched.time) == [0.2, 0.5] and list(sched.module) == [0, -1]
    net = network_for(L.sheet(2, 2), PARAMS, [0] * 4)
    log = simulate(net, PARAMS, [0.0] * 4, sched, duration=0.3)
    text = log_csv_text(log)
    lines = text.splitlines()
    assert lines[0] == "trial,time_s,module,sensor,value"
    assert len(lines) == 1 + 4 * 4 * 6
    for bad, msg in [("time_s,module\n", "header"), ("time_s,module,target_level\n1,0,2\n", "level"),
                     ("time_s,module,target_level\n1,5,0.5\n", "module 5"),
                     ("time_s,module,target_level\nx,0,0.5\n", "expected numbers")]:
        f.write_text(bad)
        with pytest.raises(InputError, match=msg):
            read_schedule(f, 4)
