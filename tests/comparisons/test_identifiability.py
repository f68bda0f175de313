"""Identifiability classes: the projection of a signature on the accepted model's span,
the classes a diagnosis reports, and the benchmark's class-aware score."""
import numpy as np
import pytest

from comparisons.diagnose import diagnose, simulate_base
from comparisons.diagnose.identifiability import CLASS_ABSORBED, _absorbed
from comparisons.logs import parse_logs
from comparisons.surrogate import SurrogateSpec, make_surrogate
from foamsim.bench_diagnose import class_right
from spring_model.params import load_params
from spring_model.protocol import load_protocol

PARAMS = load_params(None)
PROTOCOL = load_protocol("validation7")
CHANNELS = tuple((0, j) for j in (0, 1, 2, 3, 5))
OUTSIDE = ("drift", "leak", "transient", "relaxation")


def test_absorbed_fraction_in_closed_form():
    """v = J a is absorbed whole; a v orthogonal to span(J) not at all; J a + w with w
    orthogonal and |w| = |J a| half, the unabsorbed mean square |w|^2 / N."""
    rng = np.random.default_rng(0)
    J = rng.normal(size=(200, 3)) * np.array([1.0, 50.0, 1e-3])   # scaling must not matter
    a = rng.normal(size=3)
    q, _ = np.linalg.qr(J)
    w = rng.normal(size=200)
    w -= q @ (q.T @ w)
    v = J @ a
    w *= np.linalg.norm(v) / np.linalg.norm(w)
    assert _absorbed(J, v)[0] == pytest.approx(1.0, abs=1e-12)
    assert _absorbed(J, w)[0] == pytest.approx(0.0, abs=1e-12)
    frac, ms = _absorbed(J, v + w)
    assert frac == pytest.approx(0.5, abs=1e-12)
    assert ms == pytest.approx(float(w @ w) / 200, rel=1e-10)
    assert _absorbed(None, v) == (0.0, pytest.approx(float(v @ v) / 200))


def _level_mismatch(text):
    """+6 % of R0 x tanh(8 u) on the facing sensor for u > 0 (u the active level above its
    start), every trial: a quasi-static mismatch the structural term takes."""
    base, _, _ = simulate_base(PROTOCOL, PARAMS, CHANNELS)
    u = base.level - base.level[base.rest].mean()
    out = []
    for ln in text.splitlines():
        f = ln.split(",")
        if f[0] != "trial" and f[2:4] == ["0", "0"]:
            uk = float(np.interp(float(f[1]), base.t, u))
            f[4] = f"{float(f[4]) * (1 + 0.06 * np.tanh(8 * max(uk, 0.0))):.10g}"
        out.append(",".join(f))
    return "\n".join(out) + "\n"


@pytest.fixture(scope="module")
def gain_under_the_term():
    text, _ = make_surrogate(PROTOCOL, PARAMS, SurrogateSpec(effects=("gain",), seed=29,
                                                             noise=0.5, trials=3))
    return diagnose(parse_logs(_level_mismatch(text), 7), PROTOCOL, PARAMS).record


def test_a_gain_with_the_structural_term_is_reported_in_a_class_with_it(gain_under_the_term):
    rec = gain_under_the_term
    assert rec.gaps.structural.term_accepted
    assert ["structure", "gain"] in rec.not_separable, rec.not_separable
    cls = next(c for c in rec.identifiability["classes"] if c["candidate"] == "gain")
    assert cls["absorbers"] == ["structure"]
    assert cls["separable_without"] == {"structure": True}      # no larger than needed
    assert cls["fraction_without"]["structure"] < CLASS_ABSORBED
    i = rec.not_separable.index(["structure", "gain"])
    assert rec.not_separable_absorbed[i] == cls["absorbed_fraction"]
    assert "gain cannot be told from the structural term" in rec.identifiability["summary"]
    # driving the other ring modules moves the channels in ways module 1's level does not
    sep = cls["separating"]
    assert sep["protocol"] == "rotate7", sep
    assert sep["per_protocol"]["rotate7"]["separable"]
    assert sep["expected_absorbed_fraction"] < CLASS_ABSORBED
    assert "rotate7 would separate it" in rec.identifiability["summary"]
    # the class-aware score credits the unnamed gain through the reported class
    assert "gain" not in rec.selected_effects
    assert class_right(("gain",), tuple(rec.selected_effects),
                       rec.identifiability["classes"])


def test_effects_outside_the_span_are_not_in_a_class(gain_under_the_term):
    sig = gain_under_the_term.identifiability["signatures"]
    members = {m for c in gain_under_the_term.not_separable for m in c}
    for e in OUTSIDE:
        assert sig[e]["separable"] and sig[e]["absorbed_fraction"] < CLASS_ABSORBED, sig[e]
        assert e not in members


def test_a_gain_on_the_right_base_is_named_and_in_no_class():
    """Without a structural mismatch the term is not accepted, and nothing in the accepted
    model absorbs a per-channel gain: it is named, and no class holds it."""
    text, _ = make_surrogate(PROTOCOL, PARAMS, SurrogateSpec(effects=("gain",), seed=29,
                                                             noise=0.5, trials=3))
    rec = diagnose(parse_logs(text, 7), PROTOCOL, PARAMS, refit=()).record
    assert rec.selected_effects == ["gain"], rec.verdict
    assert not any("gain" in c for c in rec.not_separable), rec.not_separable
    assert rec.identifiability["signatures"]["gain"]["separable"]


def _cls(members, candidate, absorbers, separable=True):
    return {"members": members, "candidate": candidate, "absorbers": absorbers,
            "absorbed_fraction": 0.995, "fraction_without": {a: 0.4 for a in absorbers},
            "separable_without": {a: separable for a in absorbers}}


def test_class_aware_score_rule():
    sg = _cls(["structure", "gain"], "gain", ["structure"])
    assert class_right(("gain",), (), [sg])                     # unnamed, in a class
    assert not class_right(("gain",), (), [])                   # no class reported
    assert not class_right(("gain",), (), [_cls(["structure", "gain"], "gain", ["structure"],
                                                separable=False)])   # larger than needed
    assert class_right((), ("gain",), [sg])                     # named, in a class
    assert not class_right((), ("drift",), [sg])                # a false effect outside
    assert class_right(("drift",), ("drift",), [])              # exact
    assert not class_right(("drift", "gain"), ("drift",), [])


def test_an_accepted_player_is_judged_against_the_model_without_it():
    """An accepted hysteresis (h = 0.1) beside the structural term, on validation7's
    noise-free grid: its contribution s (H(d) - d) is projected on the directions of the
    model without it, span(d, the level basis per channel), computed here by hand. (With
    the play left in, the scale's direction would be H(d) and absorb it.)"""
    from comparisons import diagnose as dg
    from comparisons import effects as fx
    from comparisons.diagnose import identifiability as idf
    base = idf._experiment_base(PROTOCOL, PARAMS, CHANNELS)
    data = idf._grid_data(base, CHANNELS)
    model = dg.Model(base, data, 0.5, 3.6, None)
    C, P = len(CHANNELS), dg.STRUCT_DEGREE
    fit = dg.Fit(("structure", "hysteresis"), 3.6, {"hysteresis": np.array([0.1])}, 0.0,
                 np.array([3.6, 0.1]), None, np.zeros((C, P + 1)))
    st = dg.Setup(PROTOCOL, PARAMS, base, data, 0.5, None, 3.6, [], None, (), {}, [],
                  model, [], (0,))
    rec = idf.identifiability(st, fit, ())
    sc = base.t >= 5.0
    v = fx.play(base.d.copy(), 0.1 * np.ptp(base.d, axis=0)) - base.d
    v = (v - v[base.rest].mean(axis=0))[sc].reshape(-1)
    phi = dg.level_basis(base)[sc]
    cols = [base.d[sc].reshape(-1)]
    for c in range(C):
        for p in range(P):
            m = np.zeros((sc.sum(), C))
            m[:, c] = phi[:, p]
            cols.append(m.reshape(-1))
    J = np.column_stack(cols)
    r = v - J @ np.linalg.lstsq(J, v, rcond=None)[0]
    expect = 1 - (r @ r) / (v @ v)
    assert 0.3 < expect < 0.95                              # partly absorbed
    got = rec["signatures"]["hysteresis"]
    assert got["accepted"] and got["absorbed_fraction"] == pytest.approx(expect, abs=1e-6)
    assert got["separable"]


def test_no_experiment_is_named_for_another_cluster():
    """The built-in experiments run on validation7's cluster: a diagnosis of another layout
    names none (and simulates none: its channels need not exist there)."""
    from dataclasses import replace

    from comparisons import diagnose as dg
    from comparisons.diagnose import identifiability as idf
    base = idf._experiment_base(PROTOCOL, PARAMS, CHANNELS)
    data = idf._grid_data(base, CHANNELS)
    model = dg.Model(base, data, 0.5, 3.6, None)
    fit = dg.Fit(("gain",), 3.6, {"gain": np.ones(5)}, 0.0, np.r_[3.6, np.ones(5)], None,
                 None)
    other = replace(PROTOCOL, name="sheet", layout="sheet:4x3", sleeve=False)
    st = dg.Setup(other, PARAMS, base, data, 0.5, None, 3.6, [], None, (), {}, [], model,
                  [], (0,))
    cls = {"candidate": "transient", "absorbers": ["gain"]}
    rec = idf.separating_protocol(st, fit, cls, 0.01, 0.5)
    assert rec["protocol"] is None and rec["per_protocol"] == {}
