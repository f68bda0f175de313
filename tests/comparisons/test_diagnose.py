"""Diagnosis against the synthetic surrogate: single effects recovered, effect-free data give
``none``, misspecified forms still named right; surrogate determinism; CLI outputs."""
import json

import numpy as np
import pytest

from comparisons.cli import main as cli_main
from comparisons.diagnose import diagnose
from comparisons.logs import parse_logs
from comparisons.surrogate import SurrogateSpec, make_surrogate
from spring_model.params import load_params
from spring_model.protocol import load_protocol

PARAMS = load_params(None)
PROTOCOL = load_protocol("validation7")


def _run(effects, seed, noise=0.3, **kw):
    text, truth = make_surrogate(PROTOCOL, PARAMS, SurrogateSpec(effects=effects, seed=seed,
                                                                 noise=noise, **kw))
    return diagnose(parse_logs(text, 7), PROTOCOL, PARAMS), truth


def test_surrogate_is_deterministic_per_seed_and_leaves_out_sensor_4():
    a, ra = make_surrogate(PROTOCOL, PARAMS, SurrogateSpec(effects=("transient", "leak"),
                                                           seed=3))
    b, _ = make_surrogate(PROTOCOL, PARAMS, SurrogateSpec(effects=("transient", "leak"),
                                                          seed=3))
    c, _ = make_surrogate(PROTOCOL, PARAMS, SurrogateSpec(effects=("transient", "leak"),
                                                          seed=4))
    assert a == b and a != c
    logs = parse_logs(a, 7)
    assert logs.trials == (0, 1, 2) and (0, 4) not in logs.channels and len(logs.channels) == 5
    assert ra["synthetic"] is True


def test_noise_free_bare_simulator_fits_exactly():
    text, _ = make_surrogate(PROTOCOL, PARAMS, SurrogateSpec(effects=(), seed=0, noise=0.0))
    rec = diagnose(parse_logs(text, 7), PROTOCOL, PARAMS)
    assert rec["selected_effects"] == [] and rec["verdict"] == "none"
    assert rec["noise_floor"]["rms_pct_of_R0"] < 1e-6
    assert rec["heldout"]["base_rms"] < 1e-5, rec["heldout"]


@pytest.mark.parametrize("effect", ["drift", "leak", "transient", "relaxation", "hysteresis",
                                    "gain"])
def test_single_effect_recovered_at_low_noise(effect):
    rec, truth = _run((effect,), seed=11)
    assert rec["selected_effects"] == [effect], (rec["selected_effects"], truth["truth"])
    e = rec["effects"][effect]
    assert e["heldout_rms_after"] < e["heldout_rms_before"]
    assert e["shapley"] > 0 and e["gap_closed"] > 0.5
    if effect == "leak":
        lam = truth["truth"]["leak"]["lambda_per_s"]
        assert abs(e["params"]["lambda_per_s"]["value"] / lam - 1) < 0.15


@pytest.mark.parametrize("seed, ar", [(21, 0.0), (22, 1.0)])
def test_effect_free_sets_give_none(seed, ar):
    rec, _ = _run((), seed=seed, noise=0.5, ar_noise=ar)
    assert rec["selected_effects"] == [], rec["forward_selection"]


def test_misspecified_linear_drift_named_drift():
    rec, _ = _run(("drift",), seed=5, drift_form="linear")
    assert rec["selected_effects"] == ["drift"]


def test_cli_writes_json_and_pngs(tmp_path):
    data = tmp_path / "data.csv"
    assert cli_main(["surrogate", "--effects", "transient,leak", "--seed", "3", "--trials",
                     "3", "--out", str(data)]) == 0
    out = tmp_path / "out"
    assert cli_main(["diagnose", "--data", str(data), "--out", str(out)]) == 0
    rec = json.loads((out / "diagnosis.json").read_text())
    for k in ("selected_effects", "effects", "localisation", "noise_floor"):
        assert k in rec
    assert sorted(rec["selected_effects"]) == ["leak", "transient"]
    for e in rec["effects"].values():
        for k in ("heldout_rms_before", "heldout_rms_after", "gap_closed", "shapley", "params"):
            assert k in e
        for p in e["params"].values():
            assert len(p["folds"]) == 3 and p["spread"] >= 0
    assert set(rec["localisation"]["windows"]) == {"baseline", "inflating", "hold",
                                                   "deflating", "late"}
    assert (out / "diagnosis_channels.png").stat().st_size > 0
    assert (out / "localisation.png").stat().st_size > 0
    assert rec["seconds"] < 60
    sh = sum(rec["effects"][e]["shapley"] for e in rec["selected_effects"])
    red = rec["heldout"]["base_rms"] ** 2 - rec["heldout"]["final_rms"] ** 2
    assert abs(sh - red) < 1e-9 * max(1.0, red)          # Shapley efficiency
    assert np.isfinite(rec["noise_floor"]["rms_pct_of_R0"])


def test_effect_in_one_trial_only_does_not_transfer_and_is_not_accepted():
    rec, _ = _run(("leak",), seed=7, effect_trials=(0,))
    assert rec["selected_effects"] == []
    chk = rec["effects"]["leak"]["selection_check"]
    assert not chk["improves_every_fold"]
