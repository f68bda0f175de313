"""The FEM side of the comparison, the sweep cache, and `foamsim compare` end to end
on the CI subset (a coarse mesh; the full sweep is a benchmark, docs/compare.md)."""
import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest

from comparisons.bound import compare as cmp
from comparisons.bound.configs import Config, envelope, folds
from comparisons.bound.fem_sweep import job_key, run_sweep
from comparisons.bound.metrics import entry_errors
from comparisons.bound.quantities import fem_quantities, spring_quantities
from spring_model.layout import hex7, single
from spring_model.network import network_for
from spring_model.params import default_params, default_params_text
from spring_model.physics import spring_constants, spring_forces
from spring_model.records import to_json
from spring_model.equilibrium import solve_equilibrium

PARAMS = default_params()


def _record_from_spring(x, net, levels, params):
    """A fem.json-like record carrying the spring solution's own geometry and forces."""
    from spring_model.sensors import normal_squeeze
    sc = spring_constants(net, levels, params)
    f = spring_forces(x, net, sc)
    fm = f[net.membrane]
    q = normal_squeeze(x, net, f)
    # the FEM's edge tension is the mean hoop force of arcs j and j+1: for equal tensions
    # (a free module) an arc's hoop force is that tension
    mods = []
    for i in range(net.n_modules):
        mods.append({"center": x[net.centre[i]].tolist(),
                     "radius": float(np.linalg.norm(x[net.perimeter[i]] - x[net.centre[i]],
                                                    axis=1).mean()),
                     "pressure": 0.0,
                     "sensors": [{"position": x[net.perimeter[i, j]].tolist(),
                                  "membrane_strain": 0.0, "hoop_force": float(fm[i, j]),
                                  "contact_force": 0.0, "squeeze_force": float(q[i, j])}
                                 for j in range(6)]})
    return {"modules": mods}


def test_fem_eq1_equals_spring_eq1_on_the_spring_models_own_forces():
    # A free module: uniform membrane tension, nothing attached. Eq. (1) evaluated on a
    # record carrying the spring solution's positions and tensions must give the spring
    # model's own output (same formula on both sides), in all three sigma weightings.
    for w in ("linear", "unweighted", "local"):
        p = PARAMS.replace(sensor={"weighting": w})
        lv = np.array([0.6])
        net = network_for(single(), p, lv)
        r = solve_equilibrium(net, lv, p)
        sq = spring_quantities(r.x, net, lv, p)
        fq = fem_quantities(_record_from_spring(r.x, net, lv, p), net, p)
        assert np.allclose(fq["output"], sq["output"], rtol=1e-12), w
        assert np.allclose(entry_errors(sq["rel_position"], fq["rel_position"]), 0, atol=1e-12)
        assert fq["radius"][0] == pytest.approx(sq["radius"][0], rel=1e-12)


def test_fem_compression_term_is_A_times_the_compressive_squeeze():
    lv = np.full(7, 0.5)
    net = network_for(hex7(), PARAMS, lv)
    r = solve_equilibrium(net, lv, PARAMS)
    rec = _record_from_spring(r.x, net, lv, PARAMS)
    s0 = rec["modules"][0]["sensors"][2]
    s0["squeeze_force"] = 0.0
    base = fem_quantities(rec, net, PARAMS)["output"]
    s0["squeeze_force"] = 0.7                                  # compression counts ...
    d = fem_quantities(rec, net, PARAMS)["output"] - base
    assert d[0, 2] == pytest.approx(PARAMS.sensor.A * 0.7, rel=1e-12)
    assert np.count_nonzero(np.abs(d) > 1e-12) == 1
    s0["squeeze_force"] = -0.7                                 # ... tension does not
    assert np.allclose(fem_quantities(rec, net, PARAMS)["output"], base, atol=1e-12)
    fq = fem_quantities(rec, net, PARAMS)
    assert np.isnan(fq["contact_force"][1, 0])                 # free sensor: undefined
    assert fq["squeeze_force"][1, 0] == rec["modules"][1]["sensors"][0]["squeeze_force"]


def test_squeeze_and_stretch_agree_on_the_spring_models_own_state():
    """Both sides through the same definitions: a record carrying the spring state gives the
    spring model's own squeeze and stretch vectors (hex7, one module at 1.0, sleeved)."""
    lv = np.array([0.5, 1.0, 0.5, 0.5, 0.5, 0.5, 0.5])
    net = network_for(hex7(), PARAMS, lv, sleeve=True)
    r = solve_equilibrium(net, lv, PARAMS)
    sq = spring_quantities(r.x, net, lv, PARAMS)
    fq = fem_quantities(_record_from_spring(r.x, net, lv, PARAMS), net, PARAMS)
    assert np.allclose(fq["squeeze_force"], sq["squeeze_force"], atol=1e-12)
    q = sq["squeeze_force"]
    assert q[0, 0] > 1.0                                      # the inflated neighbour pushes
    assert q[0, 0] == pytest.approx(q[1, 3], rel=1e-6)        # and is pushed back (3rd law)
    assert q[0, 1] < -1.0                                     # the junction beside it pulls
    # a free module: equal edge tensions, so the FEM side's arc averaging is exact and the
    # stretch vectors agree
    lv1 = np.array([0.6])
    n1 = network_for(single(), PARAMS, lv1)
    r1 = solve_equilibrium(n1, lv1, PARAMS)
    s1 = spring_quantities(r1.x, n1, lv1, PARAMS)
    f1 = fem_quantities(_record_from_spring(r1.x, n1, lv1, PARAMS), n1, PARAMS)
    assert np.abs(entry_errors(s1["stretch_force"], f1["stretch_force"])).max() < 1e-9
    assert np.linalg.norm(s1["stretch_force"], axis=-1).min() > 0.1


def test_output_error_by_A_is_zero_for_identical_sides_and_grows_with_a_compression_gap():
    lv = np.full(7, 0.5)
    net = network_for(hex7(), PARAMS, lv)
    r = solve_equilibrium(net, lv, PARAMS)
    q = spring_quantities(r.x, net, lv, PARAMS)
    fem = {"stretch_abs": q["stretch_abs"].copy(), "squeeze_force": np.zeros((7, 6))}
    spring = {"stretch_abs": q["stretch_abs"], "compression_parts":
              {c: np.zeros((7, 6)) for c in ("vector", "magnitude", "squeeze")}}
    spring["compression_parts"]["magnitude"] = np.full((7, 6), 0.5)
    out = cmp.output_error_by_A([spring], [fem], A_values=(0.0, 1.0, 2.0))
    assert out["vector"]["rms"] == [0.0, 0.0, 0.0]
    assert out["magnitude"]["rms"] == pytest.approx([0.0, 0.5, 1.0])
    assert out["magnitude"]["max"] == pytest.approx([0.0, 0.5, 1.0])


def test_entry_errors_vectors_and_undefined_entries():
    a = np.zeros((1, 6, 2))
    b = a.copy()
    b[0, 3] = [3.0, 4.0]
    assert entry_errors(a, b)[0, 3] == pytest.approx(5.0)
    with pytest.raises(ValueError):
        entry_errors(np.array([np.nan, 1.0]), np.array([1.0, 1.0]))
    e = entry_errors(np.array([np.nan, 2.0]), np.array([np.nan, 1.5]))
    assert np.isnan(e[0]) and e[1] == 0.5


def test_largest_sources_finds_a_planted_error():
    # Errors planted only at sensors facing a much stronger neighbour: that source ranks first.
    c = Config("t", "t", "hex7", (0.2, 0.9, 0.2, 0.2, 0.2, 0.2, 0.2), False)
    net = network_for(hex7(), PARAMS, np.array(c.levels))
    r = solve_equilibrium(net, np.array(c.levels), PARAMS)
    q = spring_quantities(r.x, net, np.array(c.levels), PARAMS)
    ctx = cmp.sensor_context(c, net)
    ref = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in q.items()}
    planted = np.nan_to_num(ctx["level_difference"], nan=0) >= 0.3
    for k in cmp.RANKED:
        pl = planted[..., None] if np.ndim(ref[k]) == 3 else planted     # vectors (stretch)
        ref[k] = np.where(pl, ref[k] * 1.5 + 1.0, ref[k])
    src = cmp.largest_sources([q], [ref], [("t", ctx)])
    assert src[0]["name"] == "stronger_neighbour"
    assert src[0]["worst_configs"] == ["t"]


def test_sweep_caches_by_configuration_and_reports_failures(tmp_path):
    c = Config("single_0.4", "test", "single", (0.4,), False)
    bad = Config("bad_layout", "test", "sheet:0x0", (0.4,), False)
    text = default_params_text()
    r1 = run_sweep([c, bad], h=2.0, params_text=text, cache_dir=tmp_path, workers=2)
    assert r1["computed"] == ["single_0.4"] and "bad_layout" in r1["failed"]
    assert "bad_layout" not in r1["records"]
    rec = r1["records"]["single_0.4"]
    assert rec["converged"] and rec["modules"][0]["level"] == 0.4
    r2 = run_sweep([c], h=2.0, params_text=text, cache_dir=tmp_path, workers=1)
    assert r2["computed"] == [] and r2["cached"] == ["single_0.4"]
    assert r2["records"]["single_0.4"] == rec
    # the key changes with the mesh size and the parameters, not with the call
    k = job_key(c, 2.0, text, "v")
    assert k == job_key(c, 2.0, text, "v")
    assert k != job_key(c, 1.0, text, "v")
    assert k != job_key(c, 2.0, text.replace("k_membrane = 1.0", "k_membrane = 1.5"), "v")
    assert k == job_key(c, 2.0, text.replace('weighting = "linear"', 'weighting = "local"'),
                        "v")                       # the FEM does not read [sensor]
    assert not list(tmp_path.glob(".*"))         # no temporary files left behind


@pytest.fixture(scope="module")
def ci_run(tmp_path_factory):
    """`foamsim compare --subset ci` on a coarse mesh (FEM runs and folds on a 2-worker
    cluster); returns (exit status, output directory, FEM cache)."""
    from foamsim import cli as foamsim_cli
    out = tmp_path_factory.mktemp("cmp") / "out"
    cache = tmp_path_factory.mktemp("cache")
    rc = foamsim_cli.main(["compare", "--subset", "ci", "--mesh-size", "1.5", "--workers", "2",
                           "--cache", str(cache), "--out", str(out)])
    return rc, out, cache


@pytest.fixture(scope="module")
def serial_folds(ci_run, monkeypatch_module):
    """The same comparison in this process (FEM from ci_run's cache, folds serial), with a
    spy on every set of configurations the calibration sees."""
    from comparisons.bound import calibrate as cal_mod
    seen = []
    orig = cal_mod.calibrate

    def spy(configs, reference, params, **kw):
        seen.append([c.id for c in configs])
        return orig(configs, reference, params, **kw)
    monkeypatch_module.setattr(cmp, "calibrate", spy)
    monkeypatch_module.setattr("comparisons.bound.extension.calibrate", spy)
    res = cmp.run("ci", h=1.5, workers=1, cache_dir=ci_run[2], params=default_params(),
                  params_text=default_params_text(), fit_cache=False)
    return res.record, seen


def _no_seconds(x):
    """``x`` without its wall-time entries (``seconds``), which differ between runs."""
    if isinstance(x, dict):
        return {k: _no_seconds(v) for k, v in x.items() if k != "seconds"}
    if isinstance(x, list):
        return [_no_seconds(v) for v in x]
    return x


@pytest.fixture(scope="module")
def monkeypatch_module():
    mp = pytest.MonkeyPatch()
    yield mp
    mp.undo()


def test_compare_ci_writes_the_documented_outputs(ci_run):
    rc, out, _ = ci_run
    assert rc == 0
    d = json.loads((out / "compare.json").read_text())
    for k in ("families", "bound", "fem_discretisation_error", "calibrated_parameters",
              "largest_sources", "extension", "folds", "output_error_by_A", "gas_map"):
        assert k in d, k
    assert d["gas_map"] == "hardware_radius" and d["A_fitted"] is False
    for k in ("calibration_configs", "withheld_configs", "withheld_A_fixed",
              "calibrated_A_fixed_parameters"):
        assert k not in d and k not in d["bound"], k            # the single split is gone
    assert len(d["folds"]) == 5                                # one per family
    for q in ("membrane_strain", "hoop_force", "squeeze_force", "stretch_force", "output",
              "radius"):
        assert set(d["bound"]["withheld"][q]) >= {"max", "p95", "rms"}
        assert np.isfinite(d["bound"]["withheld"][q]["rms"])
        assert d["bound"]["withheld"][q]["max"] == max(f["bound"][q]["max"] for f in d["folds"])
    for mode in ("vector", "magnitude", "squeeze"):
        assert len(d["output_error_by_A"][mode]["rms"]) == 31
    assert "A" not in d["calibrated_parameters"]["fitted"]
    for f in d["files"]:
        assert (out / f).stat().st_size > 0, f
    assert any(f.startswith("render_worst") for f in d["files"])
    assert (out / "compare_report.md").read_text().startswith("# Spring model vs FEM")


# The CI subset's fits and bound at h = 1.5 mm (Debian 12, dolfinx 0.5.2; the fits are
# Nelder-Mead on cold solves, so they do not depend on the evaluation order): a 1 % change in
# the model, the FEM or the fit moves one of these. With Eq. (1)'s forces fitted the spring
# model's k_internal_min sits at its floor k_membrane in every fold: the squeeze asks for soft
# internal springs, the radius for stiff ones.
CI_FITS = {"uniform": (1.16232, 2.90985), "one_neighbour": (1.16232, 2.91497),
           "random7": (1.16232, 3.10892), "bent_sheet": (1.16232, 2.82347),
           "unequal": (1.16232, 2.77134)}
CI_BOUND_MAX = {"squeeze_force": 4.36241, "stretch_force": 15.90951, "membrane_strain": 0.31828,
                "hoop_force": 10.16105, "radius": 7.10074}
# The pneumatic model (preset ``pneumatic``) on the same FEM: (k_membrane, membrane_rest_length)
CI_FITS_PNEUMATIC = {"uniform": (1.11455, 26.83905), "one_neighbour": (1.11451, 26.78116),
                     "random7": (1.10453, 26.72699), "bent_sheet": (1.10096, 26.74784),
                     "unequal": (1.1471, 26.91036)}
CI_BOUND_MAX_PNEUMATIC = {"squeeze_force": 2.58867, "stretch_force": 5.14255,
                          "membrane_strain": 0.05192, "hoop_force": 3.49184, "radius": 0.18404}


def test_ci_subset_fits_and_bound_are_pinned(ci_run):
    d = json.loads((ci_run[1] / "compare.json").read_text())
    assert d["model"] == "spring"
    assert d["calibrated_parameters"]["fitted_quantities"][-2:] == ["stretch_force",
                                                                    "squeeze_force"]
    for f in d["folds"]:
        p = f["calibrated_parameters"]
        got = (p["k_internal_min"], p["k_internal_max"])
        assert got == pytest.approx(CI_FITS[f["withheld_family"]], rel=1e-2), f["withheld_family"]
        assert p["success"] and p["k_internal_min"] >= p["k_membrane"] * (1 - 1e-12)
    assert [f["calibrated_parameters"]["at_floor"] for f in d["folds"]] == \
        [["k_internal_min"]] * 5
    for q, v in CI_BOUND_MAX.items():
        assert d["bound"]["withheld"][q]["max"] == pytest.approx(v, rel=1e-2), q


def test_ci_subset_pneumatic_model_fits_and_bound_are_pinned(ci_run, tmp_path):
    """`foamsim compare --model pneumatic` on the CI run's FEM cache: its own fitted
    parameters, its extension candidates, the squeeze reading of the preset."""
    from foamsim import cli as foamsim_cli
    out = tmp_path / "pn"
    rc = foamsim_cli.main(["compare", "--subset", "ci", "--mesh-size", "1.5", "--workers", "1",
                           "--cache", str(ci_run[2]), "--params", "pneumatic", "--no-renders",
                           "--out", str(out)])
    assert rc == 0
    d = json.loads((out / "compare.json").read_text())
    assert d["model"] == "pneumatic"
    assert d["calibrated_parameters"]["fitted"] == ["k_membrane", "membrane_rest_length"]
    assert d["bound"]["uncalibrated_loadcell"] is None       # no internal springs to set
    for f in d["folds"]:
        p = f["calibrated_parameters"]
        got = (p["k_membrane"], p["membrane_rest_length"])
        assert got == pytest.approx(CI_FITS_PNEUMATIC[f["withheld_family"]], rel=1e-2)
        assert f["extension"]["name"] in ("link_contact", "wall_bending")
    for q, v in CI_BOUND_MAX_PNEUMATIC.items():
        assert d["bound"]["withheld"][q]["max"] == pytest.approx(v, rel=1e-2), q
    assert (out / "compare_report.md").read_text().startswith("# Pneumatic model vs FEM")


def test_folds_on_a_two_worker_cluster_equal_the_serial_folds(ci_run, serial_folds):
    d = json.loads((ci_run[1] / "compare.json").read_text())
    rec = json.loads(to_json(serial_folds[0]))
    assert rec["fem"]["computed"] == [] and len(rec["folds"]) == 5       # FEM from the cache
    assert rec["fold_fits_cached"] == [] and d["fold_fits_cached"] == []  # both fitted
    assert _no_seconds(rec["folds"]) == _no_seconds(d["folds"])
    assert rec["bound"] == d["bound"]


def test_a_rerun_reuses_the_folds_fits_and_gives_the_same_record(ci_run, monkeypatch):
    """ci_run wrote every fold's fits to its cache: a rerun fits nothing and reproduces the
    folds and the bound; another parameter file (a new key) fits again."""
    from comparisons.bound import calibrate as cal_mod
    d = json.loads((ci_run[1] / "compare.json").read_text())
    calls = []
    orig = cal_mod.calibrate

    def spy(*a, **k):
        calls.append(1)
        return orig(*a, **k)
    monkeypatch.setattr(cmp, "calibrate", spy)
    monkeypatch.setattr("comparisons.bound.extension.calibrate", spy)
    rec = json.loads(to_json(cmp.run("ci", h=1.5, workers=1, cache_dir=ci_run[2],
                                     params=default_params(),
                                     params_text=default_params_text(),
                                     renders=False).record))
    assert calls == [] and len(rec["fold_fits_cached"]) == 5
    assert rec["folds"] == d["folds"] and rec["bound"] == d["bound"]
    fd = folds([Config(**c) for c in d["configs"].values()])[0]
    keys = {i: "k" + i for i in list(fd.calibration) + ["loadcell"]}
    assert cmp.fits_key(fd, keys, default_params_text()) != \
        cmp.fits_key(fd, keys, default_params_text() + "\n# another file\n")


def test_no_withheld_configuration_reaches_calibration_or_extension_in_any_fold(serial_folds):
    """The spy saw every calibration call (base model and extension) of every fold: none of
    them contained a configuration of the family that fold withheld."""
    d, seen = serial_folds
    d = json.loads(to_json(d))
    cal_sets = {f["withheld_family"]: set(f["calibration_configs"]) for f in d["folds"]}
    fam = {i: c["family"] for i, c in d["configs"].items()}
    assert len(seen) >= 2 * len(d["folds"])                     # base + extension per fold
    for ids in seen:
        families = {fam[i] for i in ids}
        left_out = [f for f in cal_sets if f not in families]
        assert len(left_out) == 1, ids                           # exactly one family missing
        assert set(ids) == cal_sets[left_out[0]], ids
    cfgs = [Config(**c) for c in d["configs"].values()]
    assert [list(f.withheld) for f in folds(cfgs)] == [f["withheld_configs"] for f in d["folds"]]
    assert len(envelope()) > len(cfgs)                           # the CI subset is a subset


def test_compare_rejects_bad_input(tmp_path, capsys):
    from foamsim import cli as foamsim_cli
    rc = foamsim_cli.main(["compare", "--workers", "0", "--out", str(tmp_path / "o")])
    assert rc == 2
    assert "--workers 0" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_sweep_on_a_two_worker_cluster_equals_a_serial_run(tmp_path):
    """The Dask sweep (2-worker LocalCluster) gives the records of the same FEM jobs run one
    after another in this process, byte for byte but for the wall time."""
    from comparisons.bound.fem_sweep import fem_task
    cfgs = [Config(f"single_{v}", "test", "single", (v,), False) for v in (0.3, 0.8)]
    text = default_params_text()
    r = run_sweep(cfgs, h=2.0, params_text=text, cache_dir=tmp_path, workers=2)
    assert r["computed"] == [c.id for c in cfgs] and not r["failed"]
    for c in cfgs:
        serial = fem_task({"config": asdict(c), "h": 2.0, "params_text": text}, 600)
        assert serial["error"] is None
        one = json.loads(serial["json"])
        par = r["records"][c.id]
        assert one.pop("seconds") > 0 and par.pop("seconds") > 0
        assert one == par
        assert serial["npz"] == Path(r["fields"][c.id]).read_bytes()


def test_sweep_runs_on_a_running_scheduler(tmp_path):
    """--scheduler: the sweep's tasks go to a scheduler this process did not start."""
    from dask.distributed import LocalCluster
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                      dashboard_address=None) as lc:
        c = Config("single_0.6", "test", "single", (0.6,), False)
        r = run_sweep([c], h=2.0, params_text=default_params_text(), cache_dir=tmp_path,
                      scheduler=lc.scheduler_address)
    assert r["computed"] == ["single_0.6"] and r["records"]["single_0.6"]["converged"]


def test_sweep_reports_a_killed_fem_process_and_a_dead_worker(tmp_path):
    text = default_params_text()
    c = Config("single_0.4", "test", "single", (0.4,), False)
    r = run_sweep([c], h=2.0, params_text=text, cache_dir=tmp_path, workers=1,
                  command=["sh", "-c", "kill -9 $$"])
    assert r["failed"] == {"single_0.4": "killed by signal 9"} and r["records"] == {}
    r = run_sweep([c], h=2.0, params_text=text, cache_dir=tmp_path, workers=1,
                  command=["sh", "-c", "kill -9 $PPID"])          # kills the Dask worker
    assert r["failed"] == {"single_0.4": "its worker process died (crash or out-of-memory "
                                         "kill)"}
    r = run_sweep([c], h=2.0, params_text=text, cache_dir=tmp_path, workers=1,
                  command=["sh", "-c", "exec sleep 30"], timeout=1.0)
    assert r["failed"] == {"single_0.4": "ran past the 1 s timeout"}
    assert not list(tmp_path.iterdir())                       # nothing cached, no temporaries


def _processes(argv):
    import psutil
    return [p for p in psutil.process_iter(["cmdline"]) if p.info["cmdline"] == argv]


def test_interrupted_sweep_shuts_the_cluster_down_and_leaves_nothing(tmp_path):
    import time as _time
    fake = ["sleep", "61.25"]
    assert not _processes(fake)

    def progress(stage, done, total, note):
        t = _time.monotonic()
        while len(_processes(fake)) < 2 and _time.monotonic() - t < 60:
            _time.sleep(0.1)
        raise KeyboardInterrupt      # as SIGINT arrives while both FEM processes run
    cfgs = [Config(f"single_{v}", "test", "single", (v,), False) for v in (0.3, 0.4)]
    with pytest.raises(KeyboardInterrupt):
        run_sweep(cfgs, h=2.0, params_text=default_params_text(), cache_dir=tmp_path,
                  workers=2, progress=progress, command=["sh", "-c", "exec sleep 61.25"])
    t = _time.monotonic()
    while _processes(fake) and _time.monotonic() - t < 10:
        _time.sleep(0.1)
    assert not _processes(fake)          # died with their workers
    assert not list(tmp_path.iterdir())


def test_main_job_bound_section_labels_the_ci_run_and_the_cached_full_run(ci_run, tmp_path,
                                                                         monkeypatch):
    from foamsim.sections import bound
    rc, out, seen = ci_run
    d = json.loads((out / "compare.json").read_text())
    monkeypatch.setattr(cmp, "run", lambda *a, **k: cmp.ComparisonResult(record=d, arrays={}))
    lines, summ = bound.bound_section(tmp_path, PARAMS, default_params_text(), None,
                                      full_json=tmp_path / "none.json", render_png=False)
    text = "\n".join(lines)
    assert "**CI subset, run now**" in text and "no result of the current FEM code" in text
    assert sum(ln.startswith("| uniform |") or ln.startswith("| unequal |") for ln in lines) == 2
    assert summ["full"] is None and summ["ci"]["squeeze_max"] == \
        d["bound"]["withheld"]["squeeze_force"]["max"]
    # a full run of the current FEM code is shown, labelled as cached
    full = dict(d, subset="full")
    (tmp_path / "full.json").write_text(json.dumps(full))
    lines, summ = bound.bound_section(tmp_path, PARAMS, default_params_text(), None,
                                      full_json=tmp_path / "full.json", render_png=False)
    assert "**Full envelope, cached result**" in "\n".join(lines)
    # ... one of another FEM code version is not
    (tmp_path / "old.json").write_text(json.dumps(dict(full, fem=dict(d["fem"], code_version="x"))))
    lines, _ = bound.bound_section(tmp_path, PARAMS, default_params_text(), None,
                                   full_json=tmp_path / "old.json", render_png=False)
    assert "another FEM code version" in "\n".join(lines)
    # by default: a local results/compare run first, else the committed one, labelled so
    monkeypatch.setattr(bound, "FULL_COMPARE_JSON", str(tmp_path / "none.json"))
    monkeypatch.setattr(bound, "COMMITTED_COMPARE_JSON", str(tmp_path / "full.json"))
    lines, summ = bound.bound_section(tmp_path, PARAMS, default_params_text(), None,
                                      render_png=False)
    assert "**Full envelope, committed result**" in "\n".join(lines)
    assert summ["full"]["label"] == "committed result"


def test_evaluator_tries_seeded_perturbed_starts_after_a_symmetric_saddle(monkeypatch):
    """A cold solve that stops on a saddle from the exact lattice is retried from seeded
    perturbed lattices; the configuration is named in ``perturbed``; all failing -> raise."""
    from comparisons.bound import calibrate as cal
    from spring_model.errors import ConvergenceError
    from spring_model.equilibrium import lattice_guess
    c = Config("unequal_centre_high", "unequal", "hex7", (0.9, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3),
               False)
    real = cal.solve_equilibrium
    calls = []

    def solve(net, lv, p, x0=None, workspace=None):
        calls.append(x0)
        lat = lattice_guess(net, lv, p)
        if x0 is None or np.array_equal(x0, lat):
            raise ConvergenceError("stationary point is not a minimum (planted)")
        return real(net, lv, p, x0=x0, workspace=workspace)
    monkeypatch.setattr(cal, "solve_equilibrium", solve)
    ev = cal.SpringEvaluator([c], PARAMS)
    q = ev.quantities(PARAMS)
    assert ev.perturbed == {"unequal_centre_high"} and np.isfinite(q[0]["radius"]).all()
    assert len(calls) == 2                # cold lattice, first perturbed start

    def never(*a, **k):
        raise ConvergenceError("planted")
    monkeypatch.setattr(cal, "solve_equilibrium", never)
    with pytest.raises(ConvergenceError):
        cal.SpringEvaluator([c], PARAMS).quantities(PARAMS)



def test_plane_strain_check_is_embedded_with_its_status(tmp_path):
    """compare.json carries the committed 3D check's fields; a record whose sources' hash is
    not the current one is marked stale, a missing one "not run"."""
    from studies.committed import committed_studies
    committed = committed_studies()
    rec = json.loads(committed.plane_strain.read_text())
    f = tmp_path / "psc.json"
    f.write_text(json.dumps({**rec, "code_hash": committed.plane_strain_hash}))
    e = cmp.embedded_plane_strain(f, committed.plane_strain_hash)
    assert e["status"] == "embedded" and set(cmp.PSC_KEYS) <= set(e)
    assert len(e["k_2d"]) == len(e["k_3d"]) == len(e["levels"]) >= 4
    f.write_text(json.dumps({**rec, "code_hash": "0" * 64}))
    assert cmp.embedded_plane_strain(f, committed.plane_strain_hash)["status"].startswith("stale")
    assert cmp.embedded_plane_strain(f, None)["status"].startswith("stale")
    assert cmp.embedded_plane_strain(tmp_path / "none.json", "0")["status"] == "not run"
    assert cmp.embedded_plane_strain(None, "0")["status"] == "not run"
    from foamsim.report_compare import plane_strain_section
    text = "\n".join(plane_strain_section(e))
    assert "| 1 | 0.936 | 0.151 | 0.16 |" in text
