"""A wrong base (test bed (a) of docs/diagnosis.md). The surrogate's seeded parameter draws; the diagnosis refits
simulator parameters in competition with the effects, keeps effect-free default sets clean,
localises a structural remainder, and never writes a non-finite number."""
import json
import math

import numpy as np
import pytest

from comparisons import effects as fx
from comparisons import refit as rf
from comparisons.diagnose import _finite, diagnose, simulate_base
from comparisons.logs import parse_logs
from comparisons.surrogate import SurrogateSpec, make_surrogate
from spring_model.params import COMPRESSIONS, load_params
from spring_model.protocol import load_protocol
from spring_model.records import to_json

PARAMS = load_params(None)
PROTOCOL = load_protocol("validation7")
CHANNELS = tuple((0, j) for j in (0, 1, 2, 3, 5))


def test_lean_trajectory_reproduces_simulate_exactly():
    t, S, C, _ = rf.parts_trace(PROTOCOL, PARAMS, CHANNELS)
    base, out, _ = simulate_base(PROTOCOL, PARAMS, CHANNELS)
    assert np.array_equal(t, base.t)
    np.testing.assert_allclose(S + PARAMS.sensor.A * C[PARAMS.sensor.compression], out,
                               rtol=0, atol=1e-12)
    # the leak table rebuilt from an output (as for a refitted base) is the file's table
    # when the output is the file's
    np.testing.assert_array_equal(fx.leak_table_for(base.level, base.leak_levels, out),
                                  base.leak_table)
    from dataclasses import replace
    via_out = replace(base, leak_out=out)
    for lam in (0.0, 0.0071, 0.02, 0.05):
        np.testing.assert_allclose(fx.leak_signal(via_out, lam), fx.leak_signal(base, lam),
                                   rtol=0, atol=1e-12)


def test_surrogate_draws_are_seeded_recorded_and_in_range():
    spec = SurrogateSpec(effects=("drift",), seed=41, trials=2, draw_params=True)
    a, ra = make_surrogate(PROTOCOL, PARAMS, spec)
    _, rb = make_surrogate(PROTOCOL, PARAMS, SurrogateSpec(effects=("drift",), seed=41,
                                                           trials=2))
    b = ra["base_params"]
    assert b["drawn"] and not rb["base_params"]["drawn"]
    assert all(0.7 <= f <= 1.4 for f in b["factors"].values()), b["factors"]
    assert set(b["factors"]) == {"k_internal_min", "k_internal_max", "k_membrane", "A",
                                 "sleeve_stiffness"}
    assert b["compression"] in COMPRESSIONS
    assert abs(b["membrane_rest_length_factor"] - 1) <= 0.05
    assert b["values"]["k_membrane"] == b["factors"]["k_membrane"] * PARAMS.module.k_membrane
    # the draws have their own stream: the effects and R0 of the seed are unchanged
    assert ra["truth"] == rb["truth"] and ra["R0_ohm"] == rb["R0_ohm"]
    assert ra["base_mismatch"]["where"]["class"] in rf.CLASSES
    json.loads(to_json(ra))


def _diag(params_true, effects=(), seed=3, noise=0.5, trials=3, edit=None):
    text, truth = make_surrogate(PROTOCOL, params_true, SurrogateSpec(
        effects=effects, seed=seed, noise=noise, trials=trials))
    if edit is not None:
        text = edit(text)
    rec = diagnose(parse_logs(text, 7), PROTOCOL, PARAMS).record
    json.loads(to_json(rec.to_dict()))            # allow_nan=False: finite everywhere
    return rec, truth


def test_wrong_k_membrane_is_refitted_not_explained_by_an_effect():
    rec, _ = _diag(rf.with_params(PARAMS, {"k_membrane": 1.3}), trials=2)
    rp = rec.refitted_parameters
    assert rp.selected == ["k_membrane"], (rp.selected, rec.selected_effects)
    assert rec.selected_effects == []
    assert abs(rp.parameters["k_membrane"].factor - 1.3) < 0.05
    assert rp.parameters["k_membrane"].heldout_rms_after < \
        rp.parameters["k_membrane"].heldout_rms_before
    assert rp.linearisation_check["resimulated"]
    assert rp.linearisation_check["rms_pct_of_R0"] < 0.1
    assert not rec.structural["present"], rec.structural["finding"]


def test_effect_free_default_set_stays_clean():
    rec, _ = _diag(PARAMS, seed=21, trials=2)
    assert rec.selected_effects == [] and rec.refitted_parameters.selected == []
    st = rec.structural
    assert not st["present"] and st["finding"].startswith("no structural remainder")


def test_structural_remainder_is_localised_to_class_and_window():
    """A step of +6 % of R0 on the facing sensor (module 0, sensor 0) after the deflation
    (t >= 56 s), in every trial: nothing in the catalogue or the refit makes it."""
    def edit(text):
        out = []
        for ln in text.splitlines():
            f = ln.split(",")
            if f[0] != "trial" and f[2:4] == ["0", "0"] and float(f[1]) >= 56.0:
                f[4] = f"{float(f[4]) * 1.06:.10g}"
            out.append(",".join(f))
        return "\n".join(out) + "\n"
    rec, _ = _diag(PARAMS, seed=23, trials=2, edit=edit)
    st = rec.structural
    assert st["present"], st["finding"]
    assert (st["class"], st["window"]) == ("facing", "late"), st["finding"]
    assert st["finding"].startswith("facing sensor after deflation: ")
    assert st["sensor_classes"] == {"0_0": "facing", "0_1": "neighbours", "0_2": "free",
                                    "0_3": "free", "0_5": "neighbours"}


def test_non_finite_values_are_replaced_never_written():
    """A crash guarded against: a candidate that does not change the model has a zero-spread null,
    so z = -inf, which to_json refuses. Records carry None there, the paths listed."""
    bad = []
    rec = _finite({"z": -math.inf, "a": [1.0, math.nan, {"b": np.float64(np.inf)}]}, "", bad)
    assert rec == {"z": None, "a": [1.0, None, {"b": None}]}
    assert bad == ["/z", "/a/1", "/a/2/b"]
    json.loads(to_json(rec))


def test_structure_term_by_variable_projection_equals_a_direct_fit():
    """The closed-form coefficients of the structural term (inside the fit) against an
    independent nonlinear least squares over the scale and every coefficient of the plain
    basis (the same span: the term's orthogonality to the scale direction only fixes how
    the fit is split between the two)."""
    from scipy.optimize import least_squares
    from comparisons import diagnose as dg
    text, _ = make_surrogate(PROTOCOL, rf.with_params(PARAMS, {"k_membrane": 1.3}),
                             SurrogateSpec(effects=(), seed=5, noise=0.5, trials=2))
    norm = dg.normalise(parse_logs(text, 7))
    base, _, _ = simulate_base(PROTOCOL, PARAMS, norm.channels)
    data = dg.build_data(norm, base.t)
    model = dg.Model(base, data, 0.5, 1.0)
    fit = model.fit((dg.STRUCTURE,), (0, 1))
    C, P = len(data.channels), dg.STRUCT_DEGREE

    def plain(z):
        return model.predict((dg.STRUCTURE,), z[:1],
                             struct=np.column_stack([z[1:].reshape(C, P), np.zeros(C)]))

    def res(z):
        m = plain(z)
        return np.concatenate([dg.at_data(m, data, k) - data.y[k] for k in (0, 1)])
    direct = least_squares(res, np.r_[fit.scale, np.zeros(C * P)], x_scale="jac",
                           xtol=1e-14, ftol=1e-14, gtol=1e-14)
    assert fit.cost == pytest.approx(direct.cost, rel=1e-6)
    np.testing.assert_allclose(model.predict_fit(fit), plain(direct.x), rtol=0, atol=1e-4)
    assert fit.cost < model.fit((), (0, 1)).cost       # the mismatch is quasi-static
    # the term has no component along the scale's direction over the training samples
    q = model.structure_term(fit.struct, fit.effects, fit.x)
    D = np.concatenate([dg.at_data(base.d, data, k) for k in (0, 1)])
    Q = np.concatenate([dg.at_data(q, data, k) for k in (0, 1)])
    assert abs(D @ Q) < 1e-9 * np.linalg.norm(D) * np.linalg.norm(Q)


def test_quasi_static_mismatch_is_structural_not_an_effect():
    """A mismatch that is a function of the active module's level but outside the term's
    polynomial family (+6 % of R0 x tanh(8 u) for u > 0 on the facing sensor, u the level
    above its start; 0 below), every trial: the structural term takes it, no effect is named,
    and what no refit of the parameters explains is largest on the facing sensor (a refit
    takes part of the hold's offset, so the window is not pinned)."""
    base, _, _ = simulate_base(PROTOCOL, PARAMS, CHANNELS)
    u = base.level - base.level[base.rest].mean()

    def edit(text):
        out = []
        for ln in text.splitlines():
            f = ln.split(",")
            if f[0] != "trial" and f[2:4] == ["0", "0"]:
                uk = float(np.interp(float(f[1]), base.t, u))
                f[4] = f"{float(f[4]) * (1 + 0.06 * np.tanh(8 * max(uk, 0.0))):.10g}"
            out.append(",".join(f))
        return "\n".join(out) + "\n"
    rec, _ = _diag(PARAMS, seed=29, trials=3, edit=edit)
    st = rec.structural
    assert rec.selected_effects == [], rec.forward_selection[0]["candidates"]
    assert st["present"] and st["present_by"] == "structural term", st["finding"]
    assert st["class"] == "facing", st["finding"]
    assert 0.5 < st["unexplained_rms_pct_of_R0"] < 6.0, st["finding"]
    assert st["term"]["where"]["class"] == "facing", st["term"]["cells"]
    assert st["term"]["accepted"] and st["term"]["heldout_rms_after"] < \
        0.5 * st["term"]["heldout_rms_before"]
    assert rec.gaps.structural.term_accepted


def test_on_validation7_a_gain_is_mostly_a_level_function_and_a_hysteresis_is_not():
    """Why bed (b) cannot name a gain (docs/diagnosis.md): with one active module every
    channel's quasi-static output is a function of its level u, so a per-channel gain
    (g_c - 1) d_c(u) is one too, and the structural term (quadratic in u per channel, less
    w d) takes most of it; a hysteresis's offset after deflation is not a function of u.
    The fraction of each perturbation's squared norm inside the term's span, on the spring
    base, all three trials' samples."""
    from comparisons import diagnose as dg
    text, _ = make_surrogate(PROTOCOL, PARAMS, SurrogateSpec(effects=(), seed=5, noise=0.5))
    norm = dg.normalise(parse_logs(text, 7))
    base, _, _ = simulate_base(PROTOCOL, PARAMS, norm.channels)
    data = dg.build_data(norm, base.t)
    model, train = dg.Model(base, data, 0.5, 1.0), (0, 1, 2)

    def absorbed(pert):
        res = [dg.at_data(pert, data, k) for k in train]
        r0 = np.concatenate(res)
        r1 = np.concatenate(model._project((dg.STRUCTURE,), np.ones(1), train, res,
                                           base.d)[0])
        return 1.0 - (r1 @ r1) / (r0 @ r0)
    assert norm.channels == CHANNELS
    gain = [absorbed(base.d * (np.arange(len(CHANNELS)) == c)[None, :])
            for c in range(len(CHANNELS))]
    # facing, neighbours, free, free, neighbours (rf.sensor_classes)
    np.testing.assert_allclose(gain, [0.426, 0.797, 0.987, 0.993, 0.797], rtol=0.01)
    span = np.ptp(base.d, axis=0)
    for h, frac in ((0.03, 0.0384), (0.1, 0.0089)):   # the catalogue's starting widths
        assert absorbed(fx.play(base.d, h * span) - base.d) == pytest.approx(frac, rel=0.02)


@pytest.mark.parametrize("effects", [("structure",), ("structure", "leak", "relaxation")])
def test_structure_projection_equals_an_explicit_block_least_squares(effects):
    """Model._project's per-channel normal equations against the explicit form: the block
    matrix B (the level basis in one block of columns per channel), made orthogonal to the
    stacked d, solved by SVD least squares. Nominal basis, and the leaked and relaxed one."""
    from comparisons import diagnose as dg
    text, _ = make_surrogate(PROTOCOL, rf.with_params(PARAMS, {"k_membrane": 1.3}),
                             SurrogateSpec(effects=(), seed=7, noise=0.5))
    norm = dg.normalise(parse_logs(text, 7))
    base, _, _ = simulate_base(PROTOCOL, PARAMS, norm.channels)
    data = dg.build_data(norm, base.t)
    model, train = dg.Model(base, data, 0.5, 1.0), (0, 2)
    eff = tuple(sorted(effects, key=dg.ORDER.index))
    x = np.r_[1.0, [v for e in eff if e != dg.STRUCTURE for v in model.cat[e].starts[0]]]
    res = [dg.at_data(base.d, data, k) - data.y[k] for k in train]
    got, coef = model._project(eff, x, train, res, base.d)
    C, P = len(data.channels), dg.STRUCT_DEGREE
    phi = model.struct_basis(eff, x)
    B = np.zeros((sum(len(data.y[k]) for k in train), C * P))
    i = 0
    for k in train:
        pk = dg._at_grid(phi, data, k)
        for n, c in enumerate(data.ch[k]):
            B[i + n, c * P:(c + 1) * P] = pk[n]
        i += len(data.y[k])
    D = np.concatenate([dg.at_data(base.d, data, k) for k in train])
    Bo = B - np.outer(D, D @ B / (D @ D))
    r = np.concatenate(res)
    b = -np.linalg.lstsq(Bo, r, rcond=None)[0]
    np.testing.assert_allclose(np.concatenate(got), r + Bo @ b, rtol=0,
                               atol=1e-9 * np.abs(r).max())
    np.testing.assert_allclose(coef[:, :-1].reshape(-1), b, rtol=1e-7,
                               atol=1e-9 * np.abs(b).max())
