"""Diagnosis against the synthetic surrogate: single effects recovered, effect-free data give
``none``, misspecified forms still named right; surrogate determinism; CLI outputs."""
import json

import numpy as np
import pytest

from foamsim.cli import main as cli_main
from comparisons.diagnose import diagnose
from comparisons.logs import parse_logs
from comparisons.surrogate import SurrogateSpec, make_surrogate
from spring_model.params import load_params
from spring_model.protocol import load_protocol

# These cases are pinned on the vector reading, on which the diagnosis rules were fixed and
# benchmarked (docs/diagnosis.md). Under the magnitude default two would not hold: the
# relaxation case also selects a leak, and seed 2144's gain does not pass rules 1-4 (other
# data, so no false positive to test). The benchmark on the magnitude default (seeds
# 58000-58187) is in docs/diagnosis.md.
PARAMS = load_params(None).replace(sensor={"compression": "vector"})
PROTOCOL = load_protocol("validation7")


def _run(effects, seed, noise=0.3, **kw):
    """The effect catalogue alone (refit=()): these sets have the parameter file's base; the
    parameter refit is tested in test_refit.py (kept apart for the suite's time)."""
    text, truth = make_surrogate(PROTOCOL, PARAMS, SurrogateSpec(effects=effects, seed=seed,
                                                                 noise=noise, **kw))
    return diagnose(parse_logs(text, 7), PROTOCOL, PARAMS, refit=()).record, truth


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
    rec = diagnose(parse_logs(text, 7), PROTOCOL, PARAMS, refit=()).record
    assert rec.selected_effects == [] and rec.verdict == "none"
    assert rec.noise_floor.rms_pct_of_R0 < 1e-6
    assert rec.heldout.base_rms < 1e-5, rec.heldout


@pytest.mark.parametrize("effect", ["drift", "leak", "transient", "relaxation", "hysteresis",
                                    "gain"])
def test_single_effect_recovered_at_low_noise(effect):
    rec, truth = _run((effect,), seed=11)
    assert rec.selected_effects == [effect], (rec.selected_effects, truth["truth"])
    e = rec.effects[effect]
    assert e.heldout_rms_after < e.heldout_rms_before
    assert e.shapley > 0 and e.gap_closed > 0.5
    if effect == "leak":
        lam = truth["truth"]["leak"]["lambda_per_s"]
        assert abs(e.params["lambda_per_s"].value / lam - 1) < 0.15


@pytest.mark.parametrize("seed, ar", [(21, 0.0), (22, 1.0)])
def test_effect_free_sets_give_none(seed, ar):
    rec, _ = _run((), seed=seed, noise=0.5, ar_noise=ar)
    assert rec.selected_effects == [], rec.forward_selection


def test_misspecified_linear_drift_named_drift():
    rec, _ = _run(("drift",), seed=5, drift_form="linear")
    assert rec.selected_effects == ["drift"]


def test_cli_writes_json_and_pngs(tmp_path):
    data = tmp_path / "data.csv"
    assert cli_main(["surrogate", "--effects", "transient,leak", "--seed", "3", "--trials",
                     "3", "--out", str(data)]) == 0
    out = tmp_path / "out"
    assert cli_main(["diagnose", "--data", str(data), "--out", str(out)]) == 0
    rec = json.loads((out / "diagnosis.json").read_text())
    for k in ("selected_effects", "effects", "localisation", "noise_floor",
              "refitted_parameters", "structural", "gaps"):
        assert k in rec
    assert sorted(rec["selected_effects"]) == ["leak", "transient"]
    assert rec["refitted_parameters"]["selected"] == []      # the parameter file's base
    assert rec["structural"]["finding"] and rec["non_finite_replaced"] == []
    for e in rec["effects"].values():
        for k in ("heldout_rms_before", "heldout_rms_after", "gap_closed", "shapley", "params"):
            assert k in e
        for p in e["params"].values():
            assert len(p["folds"]) == 3 and p["spread"] >= 0
    assert set(rec["localisation"]["windows"]) == {"baseline", "inflating", "hold",
                                                   "deflating", "late"}
    assert (out / "diagnosis_channels.png").stat().st_size > 0
    assert (out / "localisation.png").stat().st_size > 0
    assert rec["seconds"] > 0      # timing is a benchmark's job (bench_diagnose), not a test's
    sh = sum(rec["effects"][e]["shapley"] for e in rec["selected_effects"])
    red = rec["heldout"]["base_rms"] ** 2 - rec["heldout"]["final_rms"] ** 2
    assert abs(sh - red) < 1e-9 * max(1.0, red)          # Shapley efficiency
    assert np.isfinite(rec["noise_floor"]["rms_pct_of_R0"])


def test_effect_in_one_trial_only_does_not_transfer_and_is_not_accepted():
    rec, _ = _run(("leak",), seed=7, effect_trials=(0,))
    assert rec.selected_effects == []
    chk = rec.effects["leak"].selection_check
    assert not chk["improves_every_fold"]


def test_effect_in_two_of_three_trials_improves_two_folds_and_is_not_accepted():
    """Leave-one-trial-out folds (fold k holds trial k out): a leak in trials 0 and 1 only
    improves the held-out fit of folds 0 and 1 (the leak is there) and worsens fold 2 (fitted
    on two leaking trials, tested on a clean one). Some folds but not every fold improve, so
    "improves every fold" is false and the leak is not selected."""
    rec, _ = _run(("leak",), seed=7, effect_trials=(0, 1))
    chk = rec.effects["leak"].selection_check
    assert chk["given"] == []
    before, after = np.array(chk["heldout_mse_before"]), np.array(chk["heldout_mse_after"])
    assert (after[:2] < 0.5 * before[:2]).all() and after[2] > 2 * before[2], (before, after)
    assert chk["improves_every_fold"] is False
    assert rec.selected_effects == []


def _noise_data(rho, sd, white, seed, n=3, C=5, T=701, dt=0.1):
    """A Data of pure normalised AR(1) + white noise (no model needed)."""
    from comparisons.diagnose import Data
    rng = np.random.default_rng(seed)
    t = np.arange(T) * dt
    ys = []
    for _ in range(n):
        e = rng.standard_normal((T, C)) * sd * np.sqrt(1 - rho ** 2)
        a = np.empty_like(e)
        a[0] = rng.standard_normal(C) * sd
        for i in range(1, T):
            a[i] = rho * a[i - 1] + e[i]
        a += white * rng.standard_normal(a.shape)
        a -= a[t <= 5.0 + 1e-9].mean(axis=0)
        ys.append(np.concatenate([a[:, c] for c in range(C)]))
    ts = tuple(np.tile(t, C) for _ in range(n))
    return Data(tuple(range(n)), tuple((0, j) for j in range(C)), tuple(ys), None, None,
                tuple(x >= 5.0 - 1e-9 for x in ts), ts,
                tuple(np.repeat(np.arange(C), T) for _ in range(n)), 0)


def test_null_noise_block_length_follows_the_correlation_time():
    from comparisons.diagnose import MIN_BLOCK_SAMPLES, BOOT_REPLICATES, null_noise
    ar = null_noise(_noise_data(0.9, 1.0, 0.0, seed=1))
    # AR(1) rho 0.9 at dt 0.1 s: autocorrelation 1/e at 9.5 samples
    assert 0.7 <= ar.corr_time_s <= 1.2 and ar.block_s == pytest.approx(10 * ar.corr_time_s)
    white = null_noise(_noise_data(0.0, 0.0, 1.0, seed=2))
    assert white.block_s == pytest.approx(MIN_BLOCK_SAMPLES * 0.1)
    assert ar.star[0].shape == (BOOT_REPLICATES, 5 * 651)
    again = null_noise(_noise_data(0.9, 1.0, 0.0, seed=1))
    assert np.array_equal(ar.star[1], again.star[1])             # seeded


def test_null_noise_spread_matches_the_true_noise_for_a_slow_statistic():
    """The replicates (R0 re-normalised) reproduce the spread of mean(n * d) for a slowly
    varying d under AR(1) rho 0.9, within the sampling error of 3 trials' noise."""
    from comparisons.diagnose import null_noise
    d = np.tile(np.linspace(0.0, 1.0, 651), 5)
    ratios = []
    for seed in range(4):
        star = null_noise(_noise_data(0.9, 1.0, 0.2, seed=10 + seed)).star[0]
        ratios.append(np.std(star @ d.astype(np.float32)) / len(d))
    truth = []
    for seed in range(60):
        x = _noise_data(0.9, 1.0, 0.2, seed=100 + seed, n=1)
        truth.append(x.y[0][x.score[0]] @ d / len(d))
    r = np.median(ratios) / np.std(truth)
    assert 0.6 < r < 1.5, r


def test_former_false_positive_under_ar1_noise_is_not_significant():
    """Seed 2144 (AR(1) rho 0.9 sd 1 + white 0.2) was diagnosed as `gain` before the
    significance rule: gain passed rules 1-4 by chance. Now it fails `significant` only."""
    rec, _ = _run((), seed=2144, noise=0.2, ar_noise=1.0)
    assert rec.selected_effects == []
    g = rec.forward_selection[0]["candidates"]["gain"]
    assert g["improves_every_fold"] and g["closes_gap"] and g["transfers"]
    assert not g["significant"] and g["p_value"] > rec.forward_selection[0]["alpha"]


def test_typed_record_reads_as_the_json_and_non_finite_floats_become_none():
    """Attributes of the typed record equal diagnosis.json's values; a NaN put into a typed
    field is None after ``_finite``, its path listed, as the records module states."""
    import dataclasses
    import math

    from comparisons.diagnose import Diagnosis, _finite
    text, _ = make_surrogate(PROTOCOL, PARAMS, SurrogateSpec(effects=("leak",), seed=11))
    dg = diagnose(parse_logs(text, 7), PROTOCOL, PARAMS, refit=())
    rec, js = dg.record, json.loads(dg.to_json())
    assert rec.verdict == js["verdict"] == "leak"
    assert rec.heldout.final_rms == js["heldout"]["final_rms"]
    assert rec.heldout.path[1].added == js["heldout"]["path"][1]["added"] == "leak"
    assert "added" not in js["heldout"]["path"][0]
    lam = rec.effects["leak"].params["lambda_per_s"]
    assert lam.value == js["effects"]["leak"]["params"]["lambda_per_s"]["value"]
    assert rec.effects["leak"].compared.after == js["effects"]["leak"]["compared"]["after"]
    assert rec.gaps.structural.noise_floor == js["gaps"]["structural"]["noise_floor"]
    assert rec.noise_floor.rms_pct_of_R0 == js["noise_floor"]["rms_pct_of_R0"]
    bad_eff = dataclasses.replace(rec.effects["leak"], gap_closed=math.nan)
    bad = dataclasses.replace(rec, effects={**rec.effects, "leak": bad_eff})
    with pytest.raises(ValueError):
        dataclasses.replace(dg, record=bad).to_json()
    paths = []
    fixed = _finite(bad, "", paths)
    assert fixed.effects["leak"].gap_closed is None
    assert paths == ["/effects/leak/gap_closed"]
    out = json.loads(Diagnosis(fixed, dg.base, dg.data, dg.scale, dg.final).to_json())
    assert out["effects"]["leak"]["gap_closed"] is None
    assert out["effects"]["leak"]["shapley"] == js["effects"]["leak"]["shapley"]
