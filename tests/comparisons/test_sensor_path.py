"""The sensor effects act on the corrected output d + q / s: the play and the gain see what
the hardware's sensor sees, when the structural term is in the set."""
import numpy as np
import pytest
from scipy.optimize import least_squares

from comparisons import diagnose as dg
from comparisons import effects as fx
from comparisons.logs import parse_logs
from comparisons.surrogate import SurrogateSpec, make_surrogate
from spring_model.params import load_params
from spring_model.protocol import load_protocol

PARAMS = load_params(None)
PROTOCOL = load_protocol("validation7")


def _model(effects=(), seed=5):
    text, _ = make_surrogate(PROTOCOL, PARAMS, SurrogateSpec(effects=effects, seed=seed,
                                                             noise=0.5))
    norm = dg.normalise(parse_logs(text, 7))
    base, _, _ = dg.simulate_base(PROTOCOL, PARAMS, norm.channels)
    data = dg.build_data(norm, base.t)
    return base, data, dg.Model(base, data, 0.5, 1.0)


def test_play_slips_is_the_play_and_its_pattern():
    rng = np.random.default_rng(1)
    x = np.cumsum(rng.normal(size=(400, 3)), axis=0)
    w = np.array([0.5, 2.0, 5.0])
    p, k = fx.play_slips(x, w)
    np.testing.assert_array_equal(p, fx.play(x.copy(), w))
    off = p - np.take_along_axis(x, k, axis=0)
    assert np.all(np.isclose(np.abs(off), w[None, :]) | (k == 0))
    # with the pattern held, a small change of the input moves the play by its value at k
    dx = 1e-7 * rng.normal(size=x.shape)
    p2 = fx.play(x + dx, w)
    np.testing.assert_allclose(p2 - p, np.take_along_axis(dx, k, axis=0), atol=1e-12)


def test_hysteresis_on_the_corrected_output_has_its_sign_at_the_facing_sensor():
    """Hand-built: a term q_0 = -2 s d_0 (least squares on the level basis) turns the facing
    sensor's corrected output d_0 + q_0 / s against d_0. After the inflation the play lags
    behind its input by its half-width w, so the hysteresis offset in the hold is -w x the
    sign of the corrected output's rise: opposite to what a play on d alone gives."""
    base, data, model = _model()
    s, h = 2.0, 0.1
    C = len(data.channels)
    assert data.channels[0] == (0, 0)                   # the facing sensor
    b0 = np.linalg.lstsq(model.phi, -2.0 * s * base.d[:, 0], rcond=None)[0]
    struct = np.zeros((C, dg.STRUCT_DEGREE + 1))
    struct[0, :-1] = b0
    eff = ("structure", "hysteresis")
    x = np.array([s, h])
    y = model.predict(eff, x, struct=struct)
    y_no = model.predict(("structure",), x[:1], struct=struct)
    corr = base.d[:, 0] + (model.phi @ b0) / s          # the corrected output [sim units]
    w = h * np.ptp(base.d[:, 0])
    # an explicit composition: s N[play(d + q / s, h range(d))]
    ref = s * fx.play(corr[:, None].copy(), np.array([w]))[:, 0]
    ref -= ref[base.rest].mean()
    np.testing.assert_allclose(y[:, 0], ref, atol=1e-9)
    hold = (base.t >= 42.0) & (base.t < 48.0)
    rise = np.sign(corr[hold].mean() - corr[base.rest].mean())
    assert rise == -np.sign(base.d[hold, 0].mean())     # the term turned it round
    offset = (y - y_no)[hold, 0].mean()
    assert offset == pytest.approx(-rise * s * w, rel=0.05)
    on_d = s * (fx.play(base.d[:, :1].copy(), np.array([w]))[:, 0] - base.d[:, 0])
    assert np.sign(on_d[hold].mean()) == -np.sign(offset)


def test_gain_path_projection_equals_a_direct_fit():
    """With a gain (a linear sensor path) the term's coefficients solve a linear least
    squares: the projection's cost equals a direct fit over the 2 C coefficients through
    ``predict``, w set from each trial of z by the orthogonality of q to the stacked d."""
    base, data, model = _model(("gain",))
    C, P = len(data.channels), dg.STRUCT_DEGREE
    eff = ("structure", "gain")
    rng = np.random.default_rng(2)
    x = np.r_[30.0, 1.0 + 0.2 * rng.normal(size=C)]
    train = (0, 1)
    res, _ = model._project_path(eff, x, train, model.base_for(eff, x), None)
    r_vp = np.concatenate(res)
    D = np.concatenate([dg.at_data(base.d, data, k) for k in train])

    def full(z):
        phiq = model.phi @ z.reshape(C, P).T                     # (T, C) before w
        Q = np.concatenate([dg.at_data(phiq, data, k) for k in train])
        st = np.column_stack([z.reshape(C, P), np.full(C, float(Q @ D) / float(D @ D))])
        m = model.predict(eff, x, struct=st)
        return np.concatenate([dg.at_data(m, data, k) - data.y[k] for k in train])
    sol = least_squares(full, np.zeros(C * P), method="lm", xtol=1e-14, ftol=1e-14)
    r_direct = full(sol.x)
    assert r_vp @ r_vp == pytest.approx(r_direct @ r_direct, rel=1e-8)
    # the coefficients are not unique (d_c is nearly a level function: phi z ~ d leaves q
    # ~ 0), the model is
    np.testing.assert_allclose(r_vp, r_direct, atol=1e-4 * np.abs(r_direct).max())


def test_hysteresis_path_coefficients_are_near_a_local_optimum():
    """Through the play the term is affine in its coefficients only with the switching
    pattern held; the projection (Gauss-Newton on the held pattern) is near a local
    least-squares optimum: a direct fit started from it gains under 1 % of the cost (0.2 %
    here), and it beats the term at zero by far. At the paper's scale of the data."""
    base, data, model = _model(("hysteresis",))
    C, P = len(data.channels), dg.STRUCT_DEGREE
    eff = ("structure", "hysteresis")
    x = np.array([dg.paper_scale(base, data, 48.0), 0.08])
    train = (0, 2)
    res, coef = model._project_path(eff, x, train, model.base_for(eff, x), None)
    r_vp = np.concatenate(res)
    D = np.concatenate([dg.at_data(base.d, data, k) for k in train])

    def full(z):
        phiq = model.phi @ z.reshape(C, P).T
        Q = np.concatenate([dg.at_data(phiq, data, k) for k in train])
        st = np.column_stack([z.reshape(C, P), np.full(C, float(Q @ D) / float(D @ D))])
        m = model.predict(eff, x, struct=st)
        return np.concatenate([dg.at_data(m, data, k) - data.y[k] for k in train])
    np.testing.assert_allclose(full(coef[:, :-1].reshape(-1)), r_vp, atol=1e-9)
    sol = least_squares(full, coef[:, :-1].reshape(-1), diff_step=1e-6)
    r1 = full(sol.x)
    assert r1 @ r1 >= (1 - 1e-2) * (r_vp @ r_vp)
    r0 = full(np.zeros(C * P))
    assert r_vp @ r_vp < 0.5 * (r0 @ r0)
