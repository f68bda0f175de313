"""Effect transforms against closed forms; the surrogate's leak mechanism in the simulator."""
import numpy as np

from comparisons import effects as fx


def test_drift_initial_slope_and_linear_limit():
    t = np.linspace(0, 70, 701)
    d = fx.drift_signal(t, -0.1, 30.0)
    assert abs((d[1] - d[0]) / (t[1] - t[0]) + 0.1) < 2e-3
    np.testing.assert_allclose(fx.drift_signal(t, -0.1, 1e9), -0.1 * t, atol=1e-6)


def test_transient_peaks_at_tau_with_amplitude():
    t = np.linspace(0, 70, 70001)
    y = fx.transient_signal(t, (34.0,), 5.0, 1.5)
    assert abs(y.max() - 5.0) < 1e-6 and abs(t[y.argmax()] - 35.5) < 2e-3
    assert np.all(y[t <= 34.0] == 0)


def test_prony_step_response_overshoots_and_relaxes():
    dt, tau, g = 0.1, 3.0, 0.2
    t = np.arange(0, 60, dt)
    x = (t >= 10).astype(float)[:, None]
    y = fx.prony(x, dt, [(g, tau)])[:, 0]
    k = np.searchsorted(t, 10.0)
    # discrete exact: overshoot g a**(n + 1) at n steps after the step, a = exp(-dt / tau)
    n = np.arange(0, 100)
    np.testing.assert_allclose(y[k + n], 1 + g * np.exp(-dt / tau) ** (n + 1), rtol=1e-12)
    np.testing.assert_allclose(fx.prony(-x, dt, [(g, tau)])[:, 0], -y)   # undershoot


def test_play_operator_is_rate_independent_with_branches_2w_apart():
    up = np.linspace(0, 1, 50)
    x = np.concatenate([up, up[::-1]])[:, None]
    p = fx.play(x, np.array([0.1]))[:, 0]
    # loading branch x - w, unloading branch x + w at equal x (away from the turning point)
    np.testing.assert_allclose(p[30:49], x[30:49, 0] - 0.1)
    np.testing.assert_allclose(p[-20:], x[-20:, 0] + 0.1)
    slow = np.repeat(x, 3, axis=0)
    np.testing.assert_allclose(fx.play(slow, np.array([0.1]))[::3, 0], p)


def test_play_scan_equals_the_step_by_step_recursion_exactly():
    # the prefix scan against the recursion p_k = clamp(p_(k-1), x_k - w, x_k + w), written
    # out here; only min and max act, so the two agree bit for bit
    rng = np.random.default_rng(15)
    for T in (1, 2, 3, 7, 64, 1001):
        x = np.cumsum(rng.normal(size=(T, 4)), axis=0)
        w = rng.uniform(0.0, 2.0, 4)
        p = [x[0]]
        for k in range(1, T):
            p.append(np.minimum(x[k] + w, np.maximum(x[k] - w, p[-1])))
        assert np.array_equal(fx.play(x, w), np.array(p))


def test_leaked_levels_zero_lambda_is_nominal_and_leak_matches_simulator_hook():
    from comparisons.surrogate import leak_hook
    from spring_model.actuation import make_schedule, step_levels, targets_at
    from spring_model.params import load_params
    params = load_params(None)
    cmds = ((34.0, 1, 1.0), (48.0, 1, 0.0))
    dt = params.actuation.dt
    t = np.arange(0, 701) * dt
    sched = make_schedule(cmds, 7)
    lam = 0.015
    hook = leak_hook(cmds, 1, lam, 1.0, dt)
    lv = np.full(7, 0.5)
    tg = lv.copy()
    nom, hooked = [lv[1]], [lv[1]]
    lvn = lv.copy()
    for k in range(1, len(t)):
        tg = targets_at(sched, t[k] - dt, tg)
        lvn = step_levels(lvn, tg, dt, params)
        lv = hook(t[k], step_levels(lv, tg, dt, params))
        nom.append(lvn[1])
        hooked.append(lv[1])
    nom, hooked = np.array(nom), np.array(hooked)
    span = params.module.r_max - params.module.r_min
    up = params.module.inflation_rate / span * dt
    down = params.module.deflation_rate / span * dt
    np.testing.assert_allclose(fx.leaked_levels(t, nom, cmds, 1, 0.0, up, down), nom,
                               atol=1e-12)
    mine = fx.leaked_levels(t, nom, cmds, 1, lam, up, down)
    # the hook's forward-Euler decay vs exact exponential decay: within lam^2 dt^2 / 2 a step
    assert np.max(np.abs(mine - hooked)) < 1e-3
    hold = (t > 38) & (t <= 48)
    assert np.all(np.diff(hooked[hold]) < 0) and hooked[t <= 48][-1] < 0.87


def test_shapley_additive_game_and_efficiency():
    from comparisons.diagnose import shapley
    a = {"x": 3.0, "y": 1.0, "z": 0.5}
    vals = {}
    import itertools
    for r in range(4):
        for S in itertools.combinations(a, r):
            vals[frozenset(S)] = sum(a[p] for p in S) + (2.0 if {"x", "y"} <= set(S) else 0)
    sh = shapley(vals, list(a))
    assert abs(sh["x"] - 4.0) < 1e-12 and abs(sh["y"] - 2.0) < 1e-12 and abs(sh["z"] - 0.5) < 1e-12


def test_windows_fixed_for_validation7_and_derived_otherwise():
    import dataclasses
    from comparisons.diagnose import windows_for
    from spring_model.protocol import load_protocol
    p = load_protocol("validation7")
    w = windows_for(p)
    assert [x[0] for x in w] == ["baseline", "inflating", "hold", "deflating", "late"]
    assert w[1][1:] == (34.0, 40.0) and w[-1][1] == 54.0 and w[-1][2] == float("inf")
    q = dataclasses.replace(p, name="mine", commands=((20.0, 1, 1.0), (30.0, 1, 0.0)))
    names = [x[0] for x in windows_for(q)]
    assert names == ["baseline", "inflating", "hold", "deflating", "late"]
    assert windows_for(q)[2][1:] == (26.0, 30.0)


def _level_lookup_loop(s, out):
    """The ramp search as a plain loop over samples (an independent oracle)."""
    ds = np.sign(np.diff(s))
    best, start = (0, 0), 0
    for k in range(1, len(ds) + 1):
        if k == len(ds) or ds[k] != ds[start] or ds[start] == 0:
            if ds[start] != 0 and k - start > best[1] - best[0]:
                best = (start, k)
            start = k
    idx = np.arange(best[0], best[1] + 1)
    if len(idx) < 2:
        return None
    order = np.argsort(s[idx])
    return s[idx][order], out[idx][order]


def test_level_lookup_finds_the_longest_ramp():
    # hold 0.2, ramp up to 0.8 over 61 samples, hold, shorter ramp down: the up-ramp
    s = np.r_[np.full(10, 0.2), np.linspace(0.2, 0.8, 61)[1:], np.full(20, 0.8),
              np.linspace(0.8, 0.5, 31)[1:], np.full(5, 0.5)]
    out = np.column_stack([s ** 2, -s])
    sg, og = fx.level_lookup(s, out)
    np.testing.assert_allclose(sg, np.linspace(0.2, 0.8, 61))
    np.testing.assert_allclose(og[:, 0], sg ** 2)
    assert fx.level_lookup(np.full(7, 0.3), out[:7]) is None
    assert fx.level_lookup(np.array([0.3]), out[:1]) is None
    rng = np.random.default_rng(11)
    for _ in range(200):     # plateaus, ties and sign flips against the loop
        s = np.cumsum(rng.choice([-1.0, 0.0, 1.0], size=rng.integers(1, 40)))
        out = rng.normal(size=(len(s), 2))
        a, b = fx.level_lookup(s, out), _level_lookup_loop(s, out)
        assert (a is None) == (b is None)
        if a is not None:
            np.testing.assert_array_equal(a[0], b[0])
            np.testing.assert_array_equal(a[1], b[1])
