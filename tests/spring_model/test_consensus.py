"""Consensus laws: properties of the Eq. 2 / Eq. 3 steps on a fixed linear coupling (mean
kept, contraction inside the spectral bound, divergence outside), bend measures on exact
arcs, and short runs on small sheets."""
import math
import warnings

import numpy as np
import pytest

from spring_model import FastSolver, default_params, network_for, solve_equilibrium
from spring_model.consensus import (bend_metrics, communication_feedback, consensus_step,
                                    iteration_spectrum, laplacian, proprioceptive_feedback,
                                    run_consensus, spectral_radius, strain_jacobian)
from studies.consensus import step_rate
from spring_model.errors import InputError
from spring_model.layout import bent_levels, sheet

# The laws' properties on the small 6 x 4 sheet are tested in the vector reading, whose stable
# alpha range there is wide (0.005); in the default magnitude reading alpha 0.003 already fails
# to converge on it. The default reading's consensus is pinned on the 209 sheet
# (test_headline_numbers.py).
P = default_params().replace(sensor={"compression": "vector"})
LAY = sheet(5, 4)


def linear_couplings():
    rng = np.random.default_rng(7)
    m = LAY.n_modules
    adj = (laplacian(LAY) < 0).astype(float)
    sym = 20.0 * np.eye(m) + 1.5 * adj
    skew = 0.8 * (np.triu(adj) - np.tril(adj))            # non-symmetric coupling
    rand = 20.0 * np.eye(m) + adj * rng.uniform(-2, 2, (m, m))
    return {"symmetric": sym, "non-symmetric": sym + skew, "random": rand}


@pytest.mark.parametrize("name", sorted(linear_couplings()))
def test_eq2_step_keeps_the_mean_and_contracts_inside_the_bound(name):
    J = linear_couplings()[name]
    spec = iteration_spectrum(J, LAY, "communication")
    a_crit = spec["alpha_crit"]
    assert a_crit > 0
    nb = np.asarray(LAY.neighbour)
    rng = np.random.default_rng(3)
    s0 = rng.uniform(0.2, 0.8, LAY.n_modules)
    for factor, grows in ((0.5, False), (0.9, False), (1.1, True), (1.5, True)):
        a = factor * a_crit
        rho = spectral_radius(spec, a)
        assert (rho > 1) == grows, (factor, rho)
        n = min(20000, int(math.ceil(math.log(1e-6) / math.log(rho))) + 50) if not grows \
            else int(math.ceil(math.log(1e6) / math.log(rho))) + 200
        s = s0.copy()
        d0 = np.std(J @ s)
        for _ in range(n):
            s = consensus_step(s, communication_feedback(J @ s, nb), a, clip=False)
        scale = max(1.0, float(np.abs(s).max()))
        assert abs(s.mean() - s0.mean()) < 1e-9 * scale, "Eq. 2 keeps the mean"
        d = np.std(J @ s)
        if grows:
            assert d > 1e3 * d0, f"{name} alpha = {factor} alpha_crit: {d / d0:.3g}"
        else:
            assert d < 1e-5 * d0, f"{name} alpha = {factor} alpha_crit: {d / d0:.3g}"


def test_eq3_step_drives_every_module_to_the_reference():
    J = linear_couplings()["non-symmetric"]
    spec = iteration_spectrum(J, LAY, "proprioceptive")
    nb = np.asarray(LAY.neighbour)
    s = np.full(LAY.n_modules, 0.3)
    eps_star = float(np.mean(J @ np.full(LAY.n_modules, 0.5)))
    for _ in range(3000):
        s = consensus_step(s, proprioceptive_feedback(J @ s, nb, eps_star),
                           0.5 * spec["alpha_crit"], clip=False)
    assert J @ s == pytest.approx(np.full(LAY.n_modules, eps_star), abs=1e-8)


def test_eq2_and_eq3_feedback_by_hand_with_two_and_three_neighbours():
    """Eq. (2) g_i = sum_j (eps_j - eps_i) and Eq. (3) g_i = deg_i (eps* - eps_i) over the
    neighbours j of i, on a hand-built contact graph: 0-1, 0-2, 1-2, 1-3 (degrees 2, 3, 2, 1),
    eps = (0.1, 0.2, 0.3, 0.4), eps* = 0.5."""
    nb = np.full((4, 6), -1)
    nb[0, [1, 4]] = [1, 2]
    nb[1, [0, 2, 5]] = [2, 0, 3]
    nb[2, [3, 5]] = [0, 1]
    nb[3, 2] = 1
    eps = np.array([0.1, 0.2, 0.3, 0.4])
    # 0: (0.2-0.1) + (0.3-0.1); 1: (0.1-0.2) + (0.3-0.2) + (0.4-0.2); 2: -0.2 - 0.1; 3: -0.2
    assert communication_feedback(eps, nb) == pytest.approx([0.3, 0.2, -0.3, -0.2], abs=1e-15)
    # 2 x 0.4, 3 x 0.3, 2 x 0.2, 1 x 0.1
    assert proprioceptive_feedback(eps, nb, 0.5) == pytest.approx([0.8, 0.9, 0.4, 0.1],
                                                                  abs=1e-15)


def test_contact_degrees_of_the_cluster_and_a_row():
    """hex7: the centre touches all six, each outer module the centre and its two outer
    neighbours; a 3-module row: 1, 2, 1. L = D - Adj has those degrees on its diagonal."""
    from spring_model.consensus import contact_graph
    from spring_model.layout import hex7
    for lay, deg in ((hex7(), [6, 3, 3, 3, 3, 3, 3]), (sheet(3, 1), [1, 2, 1])):
        assert contact_graph(lay)[2].tolist() == deg
        L = laplacian(lay)
        assert np.diag(L).tolist() == deg and np.allclose(L.sum(axis=1), 0.0)
        nb = np.asarray(lay.neighbour)
        assert proprioceptive_feedback(np.zeros(len(deg)), nb, 1.0).tolist() == deg


def test_step_clips_and_stuck_modules_keep_their_level():
    s = np.array([0.1, 0.5, 0.95])
    out = consensus_step(s, np.array([-1000.0, 1.0, 1000.0]), 0.01,
                         stuck=np.array([False, True, False]))
    assert out.tolist() == [0.0, 0.5, 1.0]


def arc_positions(net, R, dtheta, pitch):
    """Module centres of every row on concentric CCW arcs (same angular step), radius R for
    row 0 and R + pitch * r for row r; odd rows offset by half a step."""
    x = np.zeros((net.n_nodes, 2))
    rows = net.layout.rows
    for r in range(int(rows.max()) + 1):
        ids = np.flatnonzero(rows == r)
        th = -math.pi / 2 + dtheta * (np.arange(len(ids)) + 0.5 * (r % 2))
        x[net.centre[ids]] = (R + pitch * r) * np.column_stack([np.cos(th), np.sin(th)])
    return x


def test_bend_measures_on_exact_arcs_and_a_straight_sheet():
    lay = sheet(9, 5)
    net = network_for(lay, P, np.full(lay.n_modules, 0.5))
    dth = math.radians(4.0)
    b = bend_metrics(arc_positions(net, 800.0, dth, 60.0), net)
    assert b["bend_angle_deg"] == pytest.approx(math.degrees(7 * dth), rel=1e-12)
    kappa = np.mean([dth / (2 * (800 + 60 * r) * math.sin(dth / 2)) for r in range(5)])
    assert b["mean_curvature"] == pytest.approx(kappa, rel=1e-12)
    # concentric arcs: the chords of rows 0 and 4 (same offset) are parallel (hence the docs'
    # warning about that measure)
    assert b["row_chord_angle_deg"] == pytest.approx(0.0, abs=1e-6)
    flat = solve_equilibrium(net, np.full(lay.n_modules, 0.5), P)
    bf = bend_metrics(flat.x, net)
    assert abs(bf["bend_angle_deg"]) < 1e-6 and abs(bf["mean_curvature"]) < 1e-9
    mirrored = arc_positions(net, 800.0, dth, 60.0) * np.array([1.0, -1.0])
    # mirror image: rows now run clockwise; reverse turning sign
    assert bend_metrics(mirrored, net)["bend_angle_deg"] == pytest.approx(
        -math.degrees(7 * dth), rel=1e-12)


@pytest.fixture(scope="module")
def small_sheet():
    lay = sheet(6, 4)
    s0 = bent_levels(lay)
    net = network_for(lay, P, s0)
    return net, s0, FastSolver(net)


def test_both_laws_straighten_a_small_bent_sheet(small_sheet):
    net, s0, ws = small_sheet
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        comm = run_consensus(net, P, s0, "communication", alpha=0.005, workspace=ws,
                             max_iterations=2000)
        prop = run_consensus(net, P, s0, "proprioceptive", alpha=0.005, workspace=ws,
                             eps_star=float(comm.mean_strain[-1]), max_iterations=500)
    for r in (comm, prop):
        assert r.stop_reason == "disagreement below stop fraction", r.stop_reason
        assert r.disagreement[-1] < 0.01 * r.disagreement[0]
        assert abs(r.bend_angle_deg[-1]) < 0.2 * abs(r.bend_angle_deg[0])
    assert comm.levels.mean(axis=1) == pytest.approx(np.full(comm.iterations + 1, s0.mean()),
                                                     abs=1e-12), "no clipping: level sum kept"
    assert prop.iterations < comm.iterations


def test_noise_is_seeded(small_sheet):
    net, s0, ws = small_sheet
    kw = dict(alpha=0.005, workspace=ws, max_iterations=20, noise=0.5, seed=11)
    a = run_consensus(net, P, s0, "communication", **kw)
    b = run_consensus(net, P, s0, "communication", **kw)
    c = run_consensus(net, P, s0, "communication", **{**kw, "seed": 12})
    # Same seed: the same run up to the solver's tolerance (the shared workspace's cached
    # preconditioner may differ between runs, so not bit for bit); another seed: another run.
    assert np.abs(a.levels - b.levels).max() < 1e-6
    assert np.abs(a.levels - c.levels).max() > 1e-3


def test_spectral_bound_predicts_local_stability_on_a_small_sheet(small_sheet):
    net, s0, ws = small_sheet
    base = run_consensus(net, P, s0, "proprioceptive", alpha=0.005, workspace=ws,
                         eps_star=15.0, max_iterations=500, stop_fraction=1e-4)
    J = strain_jacobian(net, P, base.levels[-1], base.x_final, ws)
    spec = iteration_spectrum(J, net.layout, "proprioceptive")
    rng = np.random.default_rng(5)
    rates = {}
    for f in (0.8, 1.25):
        s = np.clip(base.levels[-1] + 1e-4 * rng.standard_normal(net.n_modules), 0, 1)
        r = run_consensus(net, P, s, "proprioceptive", alpha=f * spec["alpha_crit"],
                          eps_star=15.0, x0=base.x_final, workspace=ws, max_iterations=80,
                          stop_fraction=0.0)
        rates[f] = step_rate(r.levels)
    assert rates[0.8] < 1 < rates[1.25], (spec["alpha_crit"], rates)


def test_bad_arguments_are_refused(small_sheet):
    net, s0, ws = small_sheet
    with pytest.raises(InputError, match="law 'x'"):
        run_consensus(net, P, s0, "x")
    with pytest.raises(InputError, match="alpha"):
        run_consensus(net, P, s0, "communication", alpha=-1.0)
    with pytest.raises(InputError, match="stuck"):
        run_consensus(net, P, s0, "communication", stuck=(99,))
    with pytest.raises(InputError, match="eps_star"):
        run_consensus(net, P, s0, "proprioceptive", max_iterations=1)


def test_consensus_command_writes_json_plots_and_renders(tmp_path, capsys):
    import json

    from foamsim.cli import main
    out = tmp_path / "c"
    assert main(["consensus", "--out", str(out), "--sheet", "6x4", "--no-sweep",
                 "--no-robustness"]) == 0
    r = json.loads((out / "consensus.json").read_text())
    for law in ("communication", "proprioceptive"):
        for k in ("iterations", "initial_disagreement", "final_disagreement", "initial_bend",
                  "final_bend", "iterations_to_half_disagreement", "seconds", "claims"):
            assert k in r[law], k
        c = r[law]["claims"]
        # the paper's result on a bent sheet: each law straightens it (bend <= 0.1 x, the
        # disagreement <= 0.01 x the initial); each value agrees with its own numbers
        assert c["straightens"]["value"] is True, c
        for k in ("straightens_bend", "reaches_consensus"):
            assert c[k]["value"] is (c[k]["final_over_initial"] <= c[k]["threshold"]), c[k]
        assert c["straightens_bend"]["final_over_initial"] == pytest.approx(
            abs(r[law]["final_bend"] / r[law]["initial_bend"]), rel=1e-12)
    # Eq. (3) acts on every module's own error at once: faster than Eq. (2)'s diffusion
    fast = r["proprioceptive"]["claims"]["acts_faster_than_communication"]
    assert fast["value"] is True
    assert fast["iterations_to_half"] < fast["communication_iterations_to_half"]
    assert r["eps_star"] == pytest.approx(r["communication"]["final_mean_strain"])
    h = np.load(out / "consensus_history.npz")
    assert h["communication_strain"].shape == (r["communication"]["iterations"] + 1, 24)
    for f in ("fig5b_strain.png", "fig5c_block_change.png", "render_initial.png",
              "render_final_communication.png", "render_final_proprioceptive.png"):
        assert (out / f).stat().st_size > 1000, f
    capsys.readouterr()
    assert main(["consensus", "--out", str(tmp_path / "d"), "--sheet", "19by11"]) == 2
    assert "--sheet '19by11'" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


def _summary(bend, disagreement, half, change=(1.0, 0.5, 0.2)):
    from types import SimpleNamespace as NS
    return NS(initial_bend=-30.0, final_bend=bend, initial_disagreement=10.0,
              final_disagreement=disagreement, iterations_to_half_disagreement=half,
              block_change=NS(mean_change=list(change)), stop_reason="test",
              history=NS(disagreement=[10.0, 4.0, disagreement]))


def test_claims_by_hand_on_constructed_summaries():
    from spring_model.consensus import claims_for
    # bend 30 -> 2.9 deg (ratio 0.097 <= 0.1), disagreement 10 -> 0.09 (<= 0.01 x): straightens
    ok = claims_for(_summary(2.9, 0.09, 5))
    assert ok.straightens_bend.value and ok.reaches_consensus.value
    assert ok.straightens.value and ok.reaches_consensus.iterations_to_threshold == 2
    assert not ok.change_in_average_strain_non_monotonic.value      # 1, 0.5, 0.2
    assert ok.acts_faster_than_communication is None
    assert "acts_faster_than_communication" not in ok.to_dict()
    # bend 30 -> 3.1 deg (ratio 0.103): not straightened although consensus is reached
    assert not claims_for(_summary(3.1, 0.09, 5)).straightens.value
    # disagreement 10 -> 0.11: consensus not reached although the bend is gone
    nc = claims_for(_summary(0.0, 0.11, 5))
    assert nc.straightens_bend.value and not nc.straightens.value
    assert nc.reaches_consensus.iterations_to_threshold is None
    # a sign change in the block means: non-monotonic
    assert claims_for(_summary(0.0, 0.0, 5, (1.0, -0.5))).change_in_average_strain_non_monotonic.value
    # faster: fewer iterations to half the disagreement than the other law; never if it
    # does not get there, always if only it does
    other = _summary(0.0, 0.0, 8)
    assert claims_for(_summary(0.0, 0.0, 5), other).acts_faster_than_communication.value
    assert not claims_for(_summary(0.0, 0.0, 8), other).acts_faster_than_communication.value
    assert not claims_for(_summary(0.0, 0.0, None), other).acts_faster_than_communication.value
    assert claims_for(_summary(0.0, 0.0, 9),
                      _summary(0.0, 0.0, None)).acts_faster_than_communication.value


def test_importing_spring_model_does_not_import_pyvista():
    import subprocess
    import sys
    code = ("import sys, spring_model, spring_model.consensus, studies.validation, "
            "spring_model.actuation, studies.bench, studies.consensus; "
            "sys.exit('pyvista' in sys.modules or 'matplotlib' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_non_monotonic_on_constructed_series():
    from spring_model.consensus import non_monotonic, series_noise
    assert non_monotonic([-3, -2, -1, -0.5])["non_monotonic"] is False        # monotone
    r = non_monotonic([-1.5, -0.4, -0.07, 0.02, 0.03, 0.02], noise=1e-6)      # Fig. 5c-like
    assert r["non_monotonic"] and r["sign_change"] and r["largest_peak"] == pytest.approx(0.01)
    assert non_monotonic([1, 3, 2], noise=0.5)["largest_peak"] == pytest.approx(1.0)
    assert non_monotonic([1, 3, 2], noise=1.5)["non_monotonic"] is False       # within noise
    assert non_monotonic([3, 1, 2], noise=0.5)["largest_trough"] == pytest.approx(1.0)
    assert non_monotonic([0.1, -0.1], noise=0.2)["non_monotonic"] is False     # sign in noise
    assert series_noise([1.0, 2.0, 3.0], [1.0, 2.5]) == pytest.approx(0.5)


def _strip_seconds(o):
    if isinstance(o, dict):
        return {k: _strip_seconds(v) for k, v in o.items() if "seconds" not in k}
    if isinstance(o, list):
        return [_strip_seconds(v) for v in o]
    return o


def test_sweeps_on_a_dask_cluster_equal_the_serial_sweeps():
    """The alpha sweep and the robustness runs through a 2-worker Dask cluster give the serial
    records (each task has its own workspace and seed), but for the wall times."""
    from studies.consensus import alpha_sweep, robustness_runs
    from comparisons.tasks import cluster, dask_mapper, serial_map
    lay = sheet(5, 4)
    s0 = bent_levels(lay)
    net = network_for(lay, P, s0)
    ws = FastSolver(net)
    x_bent = solve_equilibrium(net, s0, P, workspace=ws).x
    comm = run_consensus(net, P, s0, "communication", x0=x_bent, workspace=ws,
                         max_iterations=300)
    eps = float(comm.mean_strain[-1])
    runs = {"communication": comm,
            "proprioceptive": run_consensus(net, P, s0, "proprioceptive", eps_star=eps,
                                            x0=x_bent, workspace=ws, max_iterations=300)}
    kw = dict(max_iterations=80, local_iterations=30)
    a_ser, nu_ser = alpha_sweep(net, P, s0, x_bent, ws, runs, eps, (0.001, 0.004, 0.02),
                                mapper=serial_map, **kw)
    r_ser, c_ser = robustness_runs(net, P, s0, x_bent, ws, runs, eps, (0.3,), (2,), 11,
                                   mapper=serial_map)
    with cluster(2) as client:
        m = dask_mapper(client)
        a_par, nu_par = alpha_sweep(net, P, s0, x_bent, ws, runs, eps, (0.001, 0.004, 0.02),
                                    mapper=m, **kw)
        r_par, c_par = robustness_runs(net, P, s0, x_bent, ws, runs, eps, (0.3,), (2,), 11,
                                       mapper=m)
    assert _strip_seconds(a_par.to_dict()) == _strip_seconds(a_ser.to_dict())
    assert _strip_seconds(r_par.to_dict()) == _strip_seconds(r_ser.to_dict())
    for law in c_ser:
        assert all(np.array_equal(x, y) for x, y in zip(c_ser[law], c_par[law]))
    # the sweep saw a stable and an unstable alpha, so the comparison covers both outcomes
    rows = a_ser.proprioceptive.runs
    assert rows[0].locally_stable_observed and not rows[-1].locally_stable_observed
