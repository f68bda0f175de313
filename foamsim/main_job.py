"""The main job (README: ``bash scripts/main.sh``): the paper's validation sequence (Fig. 4b),
both consensus laws on the 209-module sheet (Fig. 5) with the alpha sweep and robustness runs,
the existing spring-model demo, and ``index.md`` listing every figure and the key numbers.

Layout of ``--out`` (written whole or not at all):
    index.md, index.html, summary.json
    bound/        compare.json, output_error_by_A.png, bound.png (the CI subset, h = 2 mm,
                  run as a child process from the start; the committed full result beside)
    fem/          fem.json, fem_sensors.png (the CI subset's sleeved hex7, from the cache)
    diagnosis/    diagnosis.json, data_synthetic.csv, truth.json, PNGs
    validation/   validation.json, listener_traces.csv, fig4b_listener.png, ...
    consensus/    consensus.json, fig5b_strain.png, fig5c_block_change.png, renders, ...
    demo/         the spring-model demo (209 sheet solve, 7-module trace)
"""
from __future__ import annotations

import contextlib
import time
from pathlib import Path

from spring_model.records import to_json

from .outputs import staged_dir


def _claim_line(name, c):
    nums = ", ".join(f"{k} = {_fmt(v)}" for k, v in c.items() if k not in ("value", "meaning"))
    return f"- **{name}**: {c['value']}" + (f" ({nums})" if nums else "")


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def reading_rows(rec, label=None) -> list[str]:
    """Table rows of the paper's statements (a)-(d) (Sec. IV-C) for every compression reading
    of one validation record, at its weighting and A."""
    from studies.paper_check import PAPER_RATIO, RATIO_TOL
    w = rec["params"]["weighting"]
    rows = []
    for key, v in [(rec["params"]["compression"], rec["variants"][w])] + [
            (k.split("_", 1)[1], rec["variants"][k][w]) for k in rec["variants"]
            if k.startswith("compression_")]:
        n = v["numbers"]
        a = v["facing_sensor_up_then_down"]
        b = v["average_up_during_inflation"] and v["average_down_after_deflation"]
        c = v["facing_sensor_rises"] and v["others_flat_or_fall"]
        r, wo = v["ratio_deflate_over_inflate"], n["worst_other_over_facing"]
        d = r is not None and abs(r - PAPER_RATIO) <= RATIO_TOL * abs(PAPER_RATIO)
        yn = lambda x: "yes" if x else "no"
        tag = f"{label}: " if label else ""
        dflt = " (default)" if key == rec["params"]["compression"] and not label else ""
        rows.append(
            f"| {tag}{key}{dflt} | {n['facing_sensor_inflate_excess']:+.3g} / "
            f"{n['facing_sensor_deflate_excess']:+.3g} / {n['facing_sensor_end_minus_rest']:+.3g}"
            f" | {yn(a)} | {v['inflate_excess']:+.3g} / {v['deflate_excess']:+.3g} | {yn(b)} | "
            f"{'-' if wo is None else f'{wo:.3f}'}"
            f" | {yn(c)} | {'-' if r is None else f'{r:+.3f}'} | {yn(d)} |")
    return rows


READINGS_HEADER = [
    "| reading | facing sensor: inflate / deflate excess / end - rest | (a) | average: "
    "inflate / deflate | (b) | worst other / facing | (c) | ratio | (d) |",
    "|---|---|---|---|---|---|---|---|---|"]


def validation_section(rec, figs, prefix="validation/", preset=None,
                       presets=()) -> list[str]:
    """``preset`` / ``presets``: (name, validation record, Fig. 4b file) of shipped parameter
    sets shown beside the defaults (the paper-check's ``paper``, the ``pneumatic`` model)."""
    from .figures_validation import summary_lines
    c = rec["paper_ratio_comparison"]
    o = c["ours_default_variant"]
    lines = ["## Validation sequence (paper Sec. IV-C, Fig. 4b)", "",
             f"Protocol `{rec['protocol']}`: 7 modules in the sleeve at level "
             f"{rec['initial_level']:.4f} (3.5 s of inflation); module {rec['active_module']} "
             "inflates to 1 from 34 s and deflates to 0 from 48 s; the centre module listens "
             f"(its sensor {rec['facing_sensor']} faces the active module). Event metric: line "
             "fitted over the 2 s before the event, mean excess over it in (34, 48] s and "
             "(48, 62] s. Thresholds (fixed in code): average excess > 0 / < 0; facing sensor "
             "excess > 0; every other sensor's inflation excess < 10 % of the facing one's.", "",
             f"![Fig. 4b]({prefix}{figs[0]})", "", *summary_lines(rec), "",
             "Paper comparison, ratio deflate / inflate excess of the listener average:", "",
             "| | inflate | deflate | ratio |", "|---|---|---|---|",
             f"| ours ({o['weighting']}/{o['compression']}, A = {o['A']}) | "
             f"{o['inflate_excess']:+.3f} | {o['deflate_excess']:+.3f} | {o['ratio']:+.3f} |",
             f"| ours, processed as the hardware (% of R0) | "
             f"{o['inflate_excess_percent_of_R0']:+.1f} % | "
             f"{o['deflate_excess_percent_of_R0']:+.1f} % | "
             f"{o['deflate_excess_percent_of_R0'] / o['inflate_excess_percent_of_R0']:+.3f} |",
             f"| paper simulator | +12.7 | -33 | {c['paper_simulator']['ratio']:+.3f} |",
             f"| paper hardware | +18 % | -8 % | {c['paper_hardware']['ratio']:+.3f} |", "",
             f"All variants: ![variants]({prefix}{figs[1]})", "",
             f"A sweep (0 to 3): ![A sweep]({prefix}{figs[2]})", ""]
    if len(figs) > 3:
        lines += [f"The cluster with the active module inflated (cf. Fig. 1b): "
                  f"![cluster]({prefix}{figs[3]})", ""]
    lines += ["The paper's statements about its own simulator (Sec. IV-C; definitions in "
              "docs/experiments.md, study: `foamsim paper-check`) for every reading of Eq. (1), "
              f"{rec['params']['weighting']} weighting, A = {rec['params']['A']}: (a) facing "
              "sensor up after the inflation event, down after deflation, ending below rest; "
              "(b) listener average up, then down; (c) every other sensor's inflation excess "
              "< 10 % of the facing one's; (d) ratio = -2.6 +- 10 %.", "", *READINGS_HEADER,
              *reading_rows(rec)]
    shown = ([preset] if preset is not None else []) + list(presets)
    for name, prec, _ in shown:            # one table: the defaults' rows, then each preset's
        lines += reading_rows(prec, label=f"preset `{name}`")
    for name, _, pfig in shown:
        lines += ["", f"Fig. 4b with the preset `{name}` (`--params {name}`): "
                      f"![Fig. 4b, preset {name}]({prefix}{pfig})"]
    lines += [""]
    sw = rec["A_sweep"]
    for comp in [k for k in sw if k not in ("A", "default_compression")]:
        cname = comp.split("_", 1)[1] if comp.startswith("compression_") else comp
        for w, d in sw[comp].items():
            ok = [a for a, v in zip(sw["A"], d["all_criteria"]) if v]
            lines.append(f"- {w} / {cname}: all four criteria true at A = "
                         f"{', '.join(f'{a:g}' for a in ok) if ok else 'none of 0..3'}")
    lines += ["", f"Data: `{prefix}validation.json`, `{prefix}listener_traces.csv`.", ""]
    return lines


# the main job's sweep grid: a subset of `foamsim consensus`'s (spring_model.consensus
# ALPHA_SWEEP, NOISE_LEVELS, STUCK_COUNTS) that keeps the grid points around both laws'
# observed crossing (0.002, 0.004), so alpha_crit comes out the same, and one point above
# (0.006; 0.008 and 0.015 cost 40 and 60 s: their local runs leave the regime, where each
# solve takes ~0.3 s instead of ~7 ms)
# The from-bent runs stop at 300 iterations (600 in `foamsim consensus`): the slowest task,
# proprioceptive at 0.004, neither converges nor diverges and ran 600 out-of-regime steps
# (75 s); the only run that converges above the base alpha needs 220 (communication, 0.002).
DEMO_SWEEP = {"alphas": (0.001, 0.002, 0.004, 0.006), "sweep_max_iterations": 300,
              "noise_levels": (0.3, 3.0),
              "stuck_counts": (5,)}


def consensus_section(rec, figs, prefix="consensus/") -> list[str]:
    from spring_model.consensus import LAWS
    from .figures_consensus import summary_lines
    lines = ["## Strain consensus on the 209-module sheet (paper Sec. V, Fig. 5)", "",
             f"Sheet {rec['layout']} initialised bent; alpha = {rec['alpha']} level per sensor "
             f"unit; eps* = {rec['eps_star']:.4f} (final mean strain of the communication run). "
             "Stop: disagreement (sd of module strain) < 1 % of initial, or "
             f"{rec['stop_rule']['max_iterations']} iterations. Bend: mean total turning of "
             "the row centre lines (docs/experiments.md).", "",
             *summary_lines(rec), "",
             f"Both laws together: {rec['seconds_both_laws']:.2f} s (target <= 30 s).", ""]
    for law in LAWS:
        lines.append(f"Claims, {law}:")
        lines.append("")
        for name, c in rec[law]["claims"].items():
            lines.append(_claim_line(name, c))
        lines.append("")
    names = {"fig5b_strain.png": "Fig. 5b: module strain per iteration, coloured by row",
             "fig5c_block_change.png": "Fig. 5c: change in average strain every 4 iterations",
             "consensus_convergence.png": "disagreement and bend per iteration",
             "alpha_sweep.png": "alpha sweep: predicted spectral radius vs observed growth",
             "robustness.png": "robustness: sensor noise and stuck modules",
             "render_initial.png": "render: initial bent sheet (cf. Fig. 5a)",
             "render_final_communication.png": "render: final sheet, communication",
             "render_final_proprioceptive.png": "render: final sheet, proprioceptive",
             "render_final_communication_own_scale.png":
                 "render: final sheet, communication, own colour scale",
             "render_final_proprioceptive_own_scale.png":
                 "render: final sheet, proprioceptive, own colour scale"}
    for f in figs:
        lines += [f"{names.get(f, f)}:", "", f"![{f}]({prefix}{f})", ""]
    if "alpha_sweep" in rec:
        lines += ["### Effect of alpha (linearised bound vs observed)", "",
                  f"Grid: alpha = {', '.join(f'{a:g}' for a in rec['alpha_sweep']['alphas'])}"
                  f" (the main job's subset, runs from bent capped at "
                  f"{rec['alpha_sweep']['max_iterations']} iterations; `foamsim consensus` "
                  "sweeps 15 values up to 600 iterations, 4 noise levels and 3 stuck counts).",
                  "",
                  "| law | predicted alpha_crit (rho(T) = 1) | observed local crossing | "
                  "largest alpha reaching 1 % from bent | smallest alpha failing |",
                  "|---|---|---|---|---|"]
        for law in LAWS:
            d = rec["alpha_sweep"][law]
            oc = d["alpha_crit_observed"]
            lines.append(f"| {law} | {d['alpha_crit_predicted']:.4g} | "
                         f"{_fmt(oc['alpha']) if oc else 'none in grid'} | "
                         f"{d['largest_alpha_converging_from_bent']} | "
                         f"{d['smallest_alpha_failing_from_bent']} |")
        lines.append("")
        mc = rec["alpha_sweep"].get("magnitude_mode_check")
        if mc:
            lines += [f"Same test in `{mc['compression']}` compression mode ({mc['law']} law, "
                      f"eps* = {mc['eps_star']:.3f}): predicted alpha_crit = "
                      f"{mc['alpha_crit_predicted']:.4g}; observed local growth at "
                      + ", ".join(f"{r['factor']:g} x: {_fmt(r['observed_local_rate'])} "
                                  f"(predicted {r['predicted_spectral_radius']:.3f})"
                                  for r in mc["runs"])
                      + f"; prediction and observation agree on stability: {mc['all_agree']}.",
                      ""]
    if "robustness" in rec:
        lines += ["### Robustness", "", "| law | case | iterations | stop | final disagreement "
                  "/ initial | final bend [deg] | steps out of regime | solver retries |",
                  "|---|---|---|---|---|---|---|---|"]
        for law in LAWS:
            rb = rec["robustness"][law]
            cl = rb["clean"]
            lines.append(f"| {law} | clean | {cl['iterations']} | stop rule | "
                         f"{cl['final_disagreement_over_initial']:.4f} | "
                         f"{cl['final_bend']:+.3f} | {rec[law]['steps_out_of_regime']} | "
                         f"{rec[law]['solver_retries']} |")
            for r in rb["runs"]:
                lines.append(f"| {law} | {r['kind']} {r['value']} | {r['iterations']} | "
                             f"{r['stop_reason']} | {r['final_disagreement_over_initial']:.4f} | "
                             f"{r['final_bend']:+.3f} | {r['steps_out_of_regime']} | "
                             f"{r['solver_retries']} |")
        lines += ["", f"Stuck module ids: {rec['robustness']['stuck_modules']} "
                  f"(seed {rec['robustness']['seed']}); noise: {rec['robustness']['noise_unit']}.",
                  ""]
    lines += [f"Data: `{prefix}consensus.json`.", ""]
    return lines


# Time budget per section [s] on the 2-core machine (printed in the index beside the time taken)
# (targets on an idle machine; the bound's child runs beside the serial sections, so the
# sections do not sum to the total. The diagnosis takes ~31 s alone and ~33 s beside the
# bound's child, its fits one after another; docs/performance.md, "Studies")
BUDGET_S = {"validation": 40, "consensus": 150, "demo": 20, "diagnosis": 45, "fem": 90,
            "bound": 60, "total": 300}
# the FEM section shows the CI subset's sleeved configuration (module 1 at 0.25, as in the
# validation sequence) at the bound's mesh size: the bound run computes it, the section
# reads it from the shared result cache
FEM_CASE = {"config": "one_neighbour_0.25"}


def _fem_config():
    from comparisons.bound.configs import envelope
    return {c.id: c for c in envelope()}[FEM_CASE["config"]]


def fem_section(tmp, params, progress, render=True, *, h=None,
                params_text=None) -> tuple[list[str], dict]:
    """The FEM reference on one configuration (FEM_CASE) through the shared result cache
    (computed as a Dask task when missing): fem.json and a render of the deformed mesh with
    the sensors coloured by the reported membrane strain."""
    import json
    import numpy as np
    from comparisons.bound.fem_sweep import default_cache_dir, raise_failures, run_sweep
    from spring_model.params import default_params_text
    c = _fem_config()
    h = BOUND_CASE["h"] if h is None else h
    sw = run_sweep([c], h=h, params_text=params_text or default_params_text(),
                   cache_dir=default_cache_dir(), workers=1, progress=progress)
    if sw["failed"]:
        raise_failures(sw)
    rec = sw["records"][c.id]
    (tmp / "fem.json").write_text(json.dumps(rec, indent=1) + "\n")   # as ``foamsim fem``
    ms = np.array([[s["membrane_strain"] for s in m["sensors"]] for m in rec["modules"]])
    figs = []
    if render:
        from .render import render_fem_sensors
        with np.load(sw["fields"][c.id]) as f:
            pts, tris, vals = f["points"], f["triangles"], f["max_principal_strain"]
        xy = np.array([s["position"] for m in rec["modules"] for s in m["sensors"]])
        lv = ", ".join(f"{v:g}" for v in c.levels)
        render_fem_sensors(tmp / "fem_sensors.png", pts, tris, vals, xy, ms.ravel(),
                           title=f"FEM: {c.layout}{' in the sleeve' if c.sleeve else ''}, "
                                 f"levels {lv}, h = {h} mm")
        figs = ["fem_sensors.png"]
    how = "from the result cache" if c.id in sw["cached"] else "computed now"
    lines = [f"## FEM reference ({c.layout}{', sleeved' if c.sleeve else ''}, `{c.id}`)", "",
             f"`foamsim fem --layout {c.layout}{' --sleeve' if c.sleeve else ''} "
             f"--setpoints {','.join(f'{v:g}' for v in c.levels)} --mesh-size {h}` "
             f"(the sleeve at rest at level {c.rest_levels()[0]:g}; {how}): plane-strain "
             f"hyperelastic FEM (docs/fem.md), {rec['dofs']} dofs, {rec['load_steps']} load "
             f"steps, {rec['seconds']:.1f} s; max membrane overlap {rec['max_overlap']:.3g} mm "
             f"({'valid' if rec['overlap_valid'] else 'INVALID'}). Module 1 at level "
             f"{c.levels[1]:g} beside the others as in the validation sequence. Sensors "
             "(discs) coloured by the membrane strain fem.json reports, on a scale spanning "
             "the sensors' range; the mesh in grey by its maximum principal strain.", "",
             f"- membrane strain at the sensors: min {ms.min():.4f}, max {ms.max():.4f}; "
             f"centre module {ms[0].min():.4f} .. {ms[0].max():.4f}", ""]
    for f in figs:
        lines += [f"![{f}](fem/{f})", ""]
    lines += ["Data: `fem/fem.json`.", ""]
    return lines, {"dofs": rec["dofs"], "seconds": rec["seconds"], "config": c.id, "h": h,
                   "source": how,
                   "membrane_strain_range": [float(ms.min()), float(ms.max())]}
BOUND_CASE = {"subset": "ci", "h": 2.0}   # the coarsest mesh the FEM admits (the wall)
FULL_COMPARE_JSON = "results/compare/compare.json"    # where the full `compare` of docs/compare.md writes
# the committed full-envelope run (docs/compare.md, "Results"): shown when of the current FEM
# code and no newer local run exists
COMMITTED_COMPARE_JSON = str(Path(__file__).resolve().parents[1] / "docs" / "data"
                             / "compare_full" / "compare.json")
# the same run for the pneumatic module model (`foamsim compare --params pneumatic`)
COMMITTED_PNEUMATIC_JSON = str(Path(__file__).resolve().parents[1] / "docs" / "data"
                               / "compare_full_pneumatic" / "compare.json")
SIDE_BY_SIDE = ("radius", "membrane_strain", "hoop_force", "stretch_force", "squeeze_force")


def models_side_by_side(spring: dict, pneumatic: dict) -> list[str]:
    """Both models' full-envelope bounds in one table (withheld max and RMS / FEM RMS, and
    each model's Eq. (1) output error at its parameter file's reading and A)."""
    rows = ["| quantity | spring: max | spring: RMS / FEM RMS | pneumatic: max | "
            "pneumatic: RMS / FEM RMS |", "|---|---|---|---|---|"]
    for q in SIDE_BY_SIDE:
        a, b = spring["bound"]["withheld"][q], pneumatic["bound"]["withheld"][q]
        rows.append(f"| {q} | {_fmt(a['max'])} | {_fmt(a['rms_relative'])} | "
                    f"{_fmt(b['max'])} | {_fmt(b['rms_relative'])} |")
    ha, hb = spring["output_headline"], pneumatic["output_headline"]
    rows.append(f"| Eq. (1) output ({ha['compression']} / {hb['compression']}, A = "
                f"{ha['A']:g}) | {_fmt(ha['max'])} | {_fmt(ha['rms_relative'])} | "
                f"{_fmt(hb['max'])} | {_fmt(hb['rms_relative'])} |")
    return rows


def _fold_rows(rec) -> list[str]:
    rows = ["| withheld family | configs | squeeze max [N] | stretch max [N] | membrane strain "
            "max | output rms |", "|---|---|---|---|---|---|"]
    for f in rec["folds"]:
        b = f["bound"]
        rows.append(f"| {f['withheld_family']} | {len(f['withheld_configs'])} | "
                    f"{b['squeeze_force']['max']:.3g} | {b['stretch_force']['max']:.3g} | "
                    f"{b['membrane_strain']['max']:.3g} | {b['output']['rms']:.3g} |")
    return rows


class BackgroundCompare:
    """``foamsim compare`` on BOUND_CASE in a child process started at once, so that its FEM
    runs (the CI subset's 7 configurations, ~6 min of one core cold at h = 2 mm) overlap the
    spring-model sections. Its log is a private temporary file; the child gets SIGKILL if
    this process dies (PR_SET_PDEATHSIG, as the FEM runs) and ``close`` stops it (SIGTERM,
    then SIGKILL after 20 s) and removes its files on every exit path."""

    def __init__(self, params_text: str, workers: int = 2, command=None):
        import subprocess
        import sys
        import tempfile
        from comparisons.bound.fem_sweep import (LAUNCH_DYING_WITH_PARENT, ROOT,
                                                 default_cache_dir)
        self.dir = Path(tempfile.mkdtemp(prefix="foamsim-bound-"))
        (self.dir / "params.toml").write_text(params_text)
        self.out = self.dir / "run"
        c = BOUND_CASE
        cmd = [sys.executable, "-m", "foamsim", "compare", "--subset", c["subset"],
               "--mesh-size", str(c["h"]), "--workers", str(workers), "--no-renders",
               "--cache", str(default_cache_dir()), "--params", str(self.dir / "params.toml"),
               "--out", str(self.out)]
        if command is not None:            # tests
            cmd = list(command)
        self.command = "foamsim " + " ".join(cmd[3:9])
        self.log_path = self.dir / "compare.log"
        self._log = open(self.log_path, "w")
        self.t0 = time.perf_counter()
        self.p = subprocess.Popen([sys.executable, "-c", LAUNCH_DYING_WITH_PARENT, *cmd],
                                  stdout=self._log, stderr=subprocess.STDOUT,
                                  stdin=subprocess.DEVNULL, cwd=str(ROOT))
        self.seconds = None

    def _last_line(self) -> str:
        try:
            text = self.log_path.read_text(errors="replace").replace("\r", "\n")
        except OSError:
            return ""
        lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
        return lines[-1][:200] if lines else ""

    def result(self, progress=None) -> dict:
        """Wait for the child (progress: its last log line every 10 s); its compare.json, or
        the error it ended with (exit 3: ConvergenceError, 2: InputError, else
        RuntimeError)."""
        import json
        import subprocess
        from spring_model.errors import ConvergenceError, InputError
        while True:
            try:
                rc = self.p.wait(timeout=10)
                break
            except subprocess.TimeoutExpired:
                if progress is not None:
                    progress("bound (background)", None, None,
                             f"{time.perf_counter() - self.t0:.0f} s: {self._last_line()}")
        self.seconds = time.perf_counter() - self.t0
        if rc != 0:
            err = ConvergenceError if rc == 3 else InputError if rc == 2 else RuntimeError
            raise err(f"the bound's {self.command} failed (exit {rc}): {self._last_line()}")
        return json.loads((self.out / "compare.json").read_text())

    def close(self):
        import shutil
        import subprocess
        if self.p.poll() is None:
            self.p.terminate()
            try:
                self.p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait()
        self._log.close()
        shutil.rmtree(self.dir, ignore_errors=True)


def bound_section(tmp, params, params_text, progress, full_json=None,
                  render_png=True, background: BackgroundCompare | None = None
                  ) -> tuple[list[str], dict]:
    """The error bound: ``foamsim compare`` on the CI subset, run now (its FEM runs come from
    the shared result cache when present; in ``background`` when given, else here), and the
    full envelope's result when a run of the current FEM code exists at ``full_json``
    (default: a local `results/compare` run, else the committed one); each labelled."""
    import json
    from pathlib import Path
    from comparisons.bound import compare
    from comparisons.bound.fem_sweep import default_cache_dir
    from spring_model.records import to_json as _to_json
    from studies.committed import committed_studies
    from .report_compare import headline_text
    c = BOUND_CASE
    if background is not None:
        rec = background.result(progress)
    else:
        rec = compare.run(c["subset"], h=c["h"], workers=2, cache_dir=default_cache_dir(),
                          params=params, params_text=params_text, progress=progress,
                          committed=committed_studies()).record
    (tmp / "compare.json").write_text(_to_json(rec) + "\n")
    figs = []
    if render_png:
        from .figures_compare import bound_bars, output_by_A
        output_by_A(tmp / "output_error_by_A.png", rec["output_error_by_A"],
                    rec["output_headline"])
        bound_bars(tmp / "bound.png", rec["bound"], ["membrane_strain", "hoop_force",
                                                     "stretch_force", "squeeze_force", "output"])
        figs = ["output_error_by_A.png", "bound.png"]
    fem = rec["fem"]
    lines = ["## How far to trust the spring model (the bound)", "",
             f"**CI subset, run now**: `foamsim compare --subset {c['subset']} --mesh-size "
             f"{c['h']}` ({len(rec['configs'])} configurations, one or two per family; "
             f"{len(fem['computed'])} FEM runs computed now, {len(fem['cached'])} from the "
             "result cache). Leave-one-family-out: each family is withheld in turn and the spring "
             "model calibrated on the others (k_internal_min/max only; A never fitted); the "
             "bound is the max over folds. With one configuration per family this is a smoke "
             "run of the method, not the published bound.", "",
             f"- {headline_text(rec)}", "", *_fold_rows(rec), ""]
    for f in figs:
        lines += [f"![{f}](bound/{f})", ""]
    summary = {"ci": {"headline": rec["output_headline"],
                      "squeeze_max": rec["bound"]["withheld"]["squeeze_force"]["max"]},
               "full": None}
    paths = [full_json] if full_json is not None else [FULL_COMPARE_JSON, COMMITTED_COMPARE_JSON]
    seen = []
    for path in map(Path, paths):
        try:
            frec = json.loads(path.read_text()) if path.is_file() else None
        except (OSError, ValueError):
            frec = None
        seen.append((path, frec))
        if (frec and frec.get("subset") == "full" and frec.get("gas_map") == "hardware_radius"
                and frec.get("fem", {}).get("code_version") == fem["code_version"]):
            what = ("committed result" if str(path) == COMMITTED_COMPARE_JSON else
                    "cached result")
            shown = path.resolve()
            root = Path(__file__).resolve().parents[1]
            shown = shown.relative_to(root) if shown.is_relative_to(root) else path
            lines += [f"**Full envelope, {what}** (`{shown}`, written by `foamsim compare` "
                      "with the current FEM code; not run now): "
                      f"{headline_text(frec)}.", "", *_fold_rows(frec), "",
                      *_reference_lines(frec)]
            summary["full"] = {"path": str(path), "headline": frec["output_headline"],
                               "label": what}
            try:
                prec = json.loads(Path(COMMITTED_PNEUMATIC_JSON).read_text())
            except (OSError, ValueError):
                prec = None
            if prec and prec.get("fem", {}).get("code_version") == fem["code_version"] \
                    and prec.get("model") == "pneumatic":
                lines += ["**Both module models, full envelope** (committed results, the same "
                          "FEM, folds and rules; `docs/data/compare_full_pneumatic/` for the "
                          "pneumatic model, `foamsim compare --params pneumatic`):", "",
                          *models_side_by_side(frec, prec), ""]
                summary["full_pneumatic"] = {"headline": prec["output_headline"]}
            break
    else:
        why = "; ".join(f"`{p}`: " + ("none found" if r is None else
                                      "another FEM code version or pipeline, not shown")
                        for p, r in seen)
        lines += [f"**Full envelope**: no result of the current FEM code ({why}); "
                  "`foamsim compare --out results/compare` makes one (40 FEM runs and "
                  "one at h/2, and every fold's fits; its cold time is in docs/performance.md, "
                  "Studies).", ""]
    lines += ["Data: `bound/compare.json`. Method and caveats: docs/compare.md.", ""]
    return lines, summary


def _reference_lines(frec) -> list[str]:
    """What the full result says about its own reference and fits: the reference's
    uncertainty and the FEM discretisation error beside the bound."""
    out = []
    u = frec.get("reference_uncertainty", {})
    if u.get("status") == "embedded":
        named = [f"{q} ({', '.join(x['input'] for x in v['uncertain_inputs'])}: up to "
                 f"{v['largest']:.3g}, {v['ratio_to_bound']:.2f} x the bound)"
                 for q, v in u["quantities"].items() if v["uncertain_inputs"]]
        out.append("- Uncertainty of the reference (assumed FEM inputs moved one at a time): "
                   + ("; ".join(named) if named else "no input moves a quantity by more than "
                      "a fifth of its bound") + ".")
    w = frec.get("fem_discretisation_error", {}).get("worst_sleeved", {})
    if w.get("status") == "embedded":
        r = [v["ratio_to_bound"] for v in w["quantities"].values()
             if v.get("ratio_to_bound") is not None]
        out.append(f"- FEM discretisation error on `{w['configuration']['id']}` (h = "
                   + ", ".join(f"{h:g}" for h in w["configuration"]["h_values"])
                   + f" mm): at most {max(r):.3f} x the bound where estimated.")
    floor = {fam: v for fam, v in frec.get("calibrated_parameters", {}).get("at_floor",
                                                                            {}).items() if v}
    if floor:
        names = sorted({k for v in floor.values() for k in v})
        out.append(f"- At the floor k_internal_min = k_membrane (paper Fig. 2e) in "
                   f"{len(floor)} of {len(frec.get('folds', []))} folds: the data would take "
                   f"{', '.join(names)} lower.")
    und = frec.get("calibrated_parameters", {}).get("undetermined")
    if und:
        out.append(f"- Not determined by the calibration data: {', '.join(und)} (a flat "
                   "cost valley; see compare_report.md).")
    return out + [""] if out else out


DIAGNOSIS_CASE = {"effects": ("transient", "leak"), "seed": 3, "trials": 3}


def diagnosis_case(params, progress=None) -> tuple:
    """The main job's diagnosis case computed, no files: (surrogate CSV text, truth,
    Diagnosis)."""
    from comparisons.diagnose import diagnose
    from comparisons.logs import parse_logs
    from comparisons.surrogate import SurrogateSpec, make_surrogate
    from spring_model.protocol import check_protocol, load_protocol
    protocol = load_protocol("validation7")
    layout = check_protocol(protocol)
    c = DIAGNOSIS_CASE
    spec = SurrogateSpec(effects=c["effects"], seed=c["seed"], trials=c["trials"],
                         draw_params=True)
    text, truth = make_surrogate(protocol, params, spec)
    dg = diagnose(parse_logs(text, layout.n_modules, source="data_synthetic.csv"), protocol,
                  params, progress=progress)
    return text, truth, dg


def diagnosis_section(tmp, params, progress, render_png=True,
                      computed=None) -> tuple[list[str], dict]:
    """One sim-to-real diagnosis end to end on SYNTHETIC data with a WRONG BASE: surrogate
    logs with known effects from the simulator with its parameters drawn off the defaults
    (test bed (a) of docs/diagnosis.md), then ``diagnose`` blind: where (the largest residual channel
    and window; the parameters' and the structural remainder's sensor class and window),
    which parameters and effects, how far each shrinks the held-out gap.
    ``computed``: ``diagnosis_case``'s (text, truth, Diagnosis) if already at hand."""
    from .figures_diagnosis import plot_channels, plot_localisation
    case = DIAGNOSIS_CASE
    text, truth, dg = computed if computed is not None else diagnosis_case(params, progress)
    (tmp / "data_synthetic.csv").write_text(text)
    (tmp / "truth.json").write_text(to_json(truth))
    rec = dg.record
    (tmp / "diagnosis.json").write_text(dg.to_json())
    figs = []
    if render_png:
        plot_channels(tmp / "diagnosis_channels.png", dg)
        plot_localisation(tmp / "localisation.png", rec)
        figs = ["diagnosis_channels.png", "localisation.png"]
    rms = rec["localisation"]["residual_rms"]
    where = max(((ch, w, v) for ch, row in rms.items() for w, v in row.items() if v is not None),
                key=lambda r: r[2])
    h, g, b = rec["heldout"], rec["gaps"], truth["base_params"]
    rp = rec["refitted_parameters"]
    true_base = ", ".join(f"{n} x{f:.3g}" for n, f in b["factors"].items())
    pw, bm, gs = g["parameters"]["where"], g["base_mismatch"], g["structural"]
    lines = ["## Sim-to-real diagnosis (synthetic data, wrong base)", "",
             f"SYNTHETIC logs from `foamsim surrogate --draw-params` (protocol `validation7`, "
             f"true effects {' + '.join(truth['effects'])}, seed {case['seed']}, "
             f"{case['trials']} trials; the simulator's parameters drawn off the defaults: "
             f"{true_base}, compression {b['compression']}, membrane_rest_length "
             f"x{b['membrane_rest_length_factor']:.3g}), diagnosed blind by `foamsim "
             "diagnose` with the default parameters (docs/diagnosis.md). No real Foambot log "
             "has been run.", "",
             f"- **where**: the largest residual before any refit is module "
             f"{where[0].split('_')[0]} sensor {where[0].split('_')[1]} in window "
             f"`{where[1]}` ({where[2]:.3g} % of R0 RMS)"
             + (f"; the refitted parameters change the {pw['class']} sensors most, in "
                f"`{pw['window']}`" if pw else "")
             + (f"; the refitted base differs from the parameter file's most at the "
                f"{bm['class']} sensors in `{bm['window']}`" if bm["changed"] else ""),
             f"- **which parameters**: {rp['summary']} (truth: {true_base}, compression "
             f"{b['compression']})",
             f"- **which effect**: {rec['verdict']} (truth: {', '.join(truth['effects'])})",
             f"- **how far**: held-out residual RMS {h['base_rms']:.3g} -> {h['final_rms']:.3g} "
             f"% of R0 (noise floor {rec['noise_floor']['rms_pct_of_R0']:.3g} % of R0); "
             f"without the refitted parameters {g['parameters']['heldout_rms_without']:.3g}, "
             f"without the effects {g['effects']['heldout_rms_without']:.3g}",
             "- **quasi-static structural term** (a per-channel function of the active "
             "level): " + (f"accepted, held-out RMS {gs['heldout_rms_without']:.3g} -> "
                           f"{gs['heldout_rms_final']:.3g} % of R0 with it"
                           if gs["term_accepted"] else "not accepted"),
             f"- **structural remainder**: {rec['structural']['finding']}"]
    lines += [f"- step {i + 1}: {x}" for i, x in enumerate(h["shrinkage"])]
    lines += [""]
    for f in figs:
        lines += [f"![{f}](diagnosis/{f})", ""]
    lines += ["Data: `diagnosis/diagnosis.json`, `diagnosis/data_synthetic.csv`, "
              "`diagnosis/truth.json`.", ""]
    summary = {"truth": list(truth["effects"]), "verdict": rec["verdict"],
               "selected_effects": rec["selected_effects"],
               "refitted_parameters": rp["selected"], "true_base": b,
               "structural": rec["structural"]["finding"],
               "where": {"channel": where[0], "window": where[1], "rms_pct_of_R0": where[2]},
               "heldout_rms": [h["base_rms"], h["final_rms"]]}
    return lines, summary


def _budget_line(name, seconds):
    b = BUDGET_S[name]
    return f"- {name}: {seconds:.1f} s (budget {b} s{'' if seconds <= b else ': OVER'})"


def run_main_job(out, params, *, params_text=None, render=True, include_demo=True,
                 include_fem=True, include_bound=True, progress=None) -> int:
    from studies import consensus, validation
    from spring_model.params import load_params, preset_names
    from . import figures_consensus, figures_validation
    from .progress import Progress
    progress = progress or Progress()
    t_all = time.perf_counter()
    from spring_model.params import default_params_text
    params_text = params_text or default_params_text()
    bg = None
    with staged_dir(out) as tmp, contextlib.ExitStack() as stack:
        if include_fem and include_bound:     # the bound's FEM runs overlap what follows
            bg = BackgroundCompare(params_text)
            stack.callback(bg.close)
        (tmp / "validation").mkdir()
        (tmp / "consensus").mkdir()
        (tmp / "diagnosis").mkdir()
        progress("main job", None, None, "1/6 validation sequence")
        t0 = time.perf_counter()
        vres = validation.run_validation(params, progress=progress)
        vrec = vres.record
        vfigs = figures_validation.write_outputs(tmp / "validation", vres, render=render)
        preset = None
        if "paper" in preset_names():      # the paper-check study's preset, if one is shipped
            pres = validation.run_validation(load_params("paper"), progress=progress)
            figures_validation.plot_fig4b(tmp / "validation" / "fig4b_preset_paper.png", pres)
            (tmp / "validation" / "validation_preset_paper.json").write_text(pres.to_json())
            preset = ("paper", pres.record, "fig4b_preset_paper.png")
        others = []
        if "pneumatic" in preset_names():  # the pneumatic module model beside the spring model
            nres = validation.run_validation(load_params("pneumatic"), progress=progress)
            figures_validation.plot_fig4b(tmp / "validation" / "fig4b_preset_pneumatic.png",
                                          nres)
            (tmp / "validation" / "validation_preset_pneumatic.json").write_text(nres.to_json())
            others.append(("pneumatic", nres.record, "fig4b_preset_pneumatic.png"))
        t_val = time.perf_counter() - t0
        progress("main job", None, None, f"validation {t_val:.1f} s; 2/6 consensus")
        t0 = time.perf_counter()
        from .runtime import sweep_mapper
        with sweep_mapper(2, None) as mapper:      # the sweeps on a 2-worker Dask cluster
            cexp = consensus.run_experiment(params, progress=progress, mapper=mapper,
                                            **DEMO_SWEEP)
        crec = cexp.record
        cfigs = figures_consensus.write_outputs(tmp / "consensus", cexp, render=render)
        t_con = time.perf_counter() - t0
        progress("main job", None, None, f"consensus {t_con:.1f} s; 3/6 diagnosis")
        t0 = time.perf_counter()
        dlines, dsum = diagnosis_section(tmp / "diagnosis", params, progress)
        t_dia = time.perf_counter() - t0
        progress("main job", None, None, f"diagnosis {t_dia:.1f} s; 4/6 the bound (CI "
                 "subset, running in the background since the start)")
        t0 = time.perf_counter()
        blines, bsum = [], None
        if bg is not None:
            (tmp / "bound").mkdir()
            blines, bsum = bound_section(tmp / "bound", params, params_text, progress,
                                         render_png=render, background=bg)
            bsum["background_seconds"] = bg.seconds
        t_bnd = time.perf_counter() - t0
        progress("main job", None, None, f"bound {t_bnd:.1f} s; 5/6 FEM")
        t0 = time.perf_counter()
        flines, fsum = [], None
        if include_fem:
            (tmp / "fem").mkdir()
            flines, fsum = fem_section(tmp / "fem", params, progress, render=render,
                                       params_text=params_text)
        t_fem = time.perf_counter() - t0
        progress("main job", None, None, f"FEM {t_fem:.1f} s; 6/6 spring-model demo")
        lines = ["# foamsim main job", "",
                 "Reproduces the paper's validation sequence (Fig. 4b) and strain consensus "
                 "(Fig. 5) with the spring model, and goes past them (alpha, robustness). "
                 "Every claim is printed true or false with its number; thresholds are fixed in "
                 "code (studies/validation.py, studies/consensus.py; definitions in "
                 "docs/experiments.md).", ""]
        lines += validation_section(vrec, vfigs, preset=preset, presets=others)
        lines += consensus_section(crec, cfigs)
        lines += flines
        lines += blines
        lines += dlines
        t_demo = 0.0
        if include_demo:
            from .demo import write_demo
            t0 = time.perf_counter()
            (tmp / "demo").mkdir()
            write_demo(tmp / "demo", params, progress=progress)
            t_demo = time.perf_counter() - t0
            lines += ["## Spring-model demo", "",
                      "See [demo/index.md](demo/index.md) ([html](demo/index.html)).", ""]
        total = time.perf_counter() - t_all
        lines += ["## Timing (time taken and budget per section)", "",
                  _budget_line("validation", t_val),
                  _budget_line("consensus", t_con) + f"; both laws "
                  f"{crec['seconds_both_laws']:.1f} s, the rest alpha sweep, robustness, "
                  "figures, renders",
                  _budget_line("diagnosis", t_dia),
                  _budget_line("bound", t_bnd) + " (waited for after the diagnosis; the "
                  "CI subset ran in the background from the start"
                  + (f", {bg.seconds:.0f} s in all" if bg is not None and bg.seconds else "")
                  + "; cold: 7 FEM runs at h = 2 mm, cached: the folds' calibrations only)",
                  _budget_line("fem", t_fem) + " (from the cache the bound run filled)",
                  _budget_line("demo", t_demo), _budget_line("total", total), ""]
        summary = {
            "validation": {w: {k: vrec["variants"][w][k] for k in (
                "inflate_excess", "deflate_excess", "average_up_during_inflation",
                "average_down_after_deflation", "facing_sensor_rises", "others_flat_or_fall")}
                for w in ("linear", "unweighted", "local")},
            "paper_ratio_comparison": vrec["paper_ratio_comparison"],
            "consensus_claims": crec["claims"],
            "consensus": {law: {k: crec[law][k] for k in (
                "iterations", "seconds", "initial_disagreement", "final_disagreement",
                "initial_bend", "final_bend", "iterations_to_half_disagreement")}
                for law in consensus.LAWS},
            "alpha_crit": {law: {"predicted": crec["alpha_sweep"][law]["alpha_crit_predicted"],
                                 "observed": crec["alpha_sweep"][law]["alpha_crit_observed"]}
                           for law in consensus.LAWS} if "alpha_sweep" in crec else None,
            "diagnosis": dsum,
            "fem": fsum,
            "bound": bsum,
            "seconds": {"validation": t_val, "consensus": t_con, "diagnosis": t_dia,
                        "fem": t_fem, "bound": t_bnd, "demo": t_demo, "total": total},
            "budget_seconds": BUDGET_S,
        }
        from .html import markdown_to_html
        (tmp / "summary.json").write_text(to_json(summary))
        md = "\n".join(lines) + "\n"
        (tmp / "index.md").write_text(md)
        (tmp / "index.html").write_text(markdown_to_html(md, "foamsim main job"))
        if include_demo:
            dmd = (tmp / "demo" / "index.md").read_text()
            (tmp / "demo" / "index.html").write_text(markdown_to_html(dmd, "foamsim demo"))
    print(f"main job: {total:.1f} s -> {out}/index.md")
    return 0
