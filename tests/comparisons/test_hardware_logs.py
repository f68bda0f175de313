"""Hardware-shaped logs: the listener's five recorded sensors only (the paper's unrecorded
sensor absent), a logger clock of its own with jitter (not the simulator's steps), a
response scale the diagnosis is not told, per-sensor baselines, three trials. Each
catalogued effect alone is named, and an effect-free set stays clean."""
import numpy as np
import pytest

from comparisons.diagnose import diagnose
from comparisons.effects import NAMES
from comparisons.logs import parse_logs
from comparisons.surrogate import UNRECORDED_SENSOR, SurrogateSpec, make_surrogate
from spring_model.params import load_params
from spring_model.protocol import load_protocol

PARAMS = load_params(None)
PROTOCOL = load_protocol("validation7")
HW = {"sample_dt": 0.13, "clock_jitter": 0.01, "scale_factor": 0.8, "noise": 0.5,
      "trials": 3}


def _logs(effects, seed):
    text, truth = make_surrogate(PROTOCOL, PARAMS, SurrogateSpec(effects=effects, seed=seed,
                                                                 **HW))
    return parse_logs(text, 7), truth


def test_the_logs_are_hardware_shaped():
    logs, truth = _logs((), 3200)
    assert {m for m, _ in logs.channels} == {PROTOCOL.listener}
    assert UNRECORDED_SENSOR not in {s for _, s in logs.channels} and len(logs.channels) == 5
    t = [logs.channel(k, *logs.channels[0]).time for k in logs.trials]
    assert len(logs.trials) == 3
    assert not np.allclose(t[0][:50], t[1][:50])              # each trial its own clock
    dt = np.diff(t[0])
    assert 0.08 < np.median(dt) < 0.18 and dt.std() > 0.003     # jittered, not 0.1 s steps
    assert len(set(np.round(list(truth["R0_ohm"].values()), 3))) == 5


@pytest.mark.parametrize("effect", ("none",) + NAMES)
def test_each_effect_is_named_from_hardware_shaped_logs(effect):
    i = (("none",) + NAMES).index(effect)
    effects = () if effect == "none" else (effect,)
    logs, _ = _logs(effects, 3200 + i)
    rec = diagnose(logs, PROTOCOL, PARAMS, refit=()).record
    assert rec.selected_effects == list(effects), (rec.verdict, rec.not_separable)
    assert rec.samples_outside_protocol == 0
