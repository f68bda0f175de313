"""The main job (README: ``bash scripts/main.sh``): the paper's validation sequence (Fig. 4b),
both consensus laws on the 209-module sheet (Fig. 5) with the alpha sweep and robustness runs,
the existing spring-model demo, and ``index.md`` listing every figure and the key numbers.
Each section's text and files come from its module in ``foamsim.sections``; this module runs
them in turn, times them and writes the index.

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

from spring_model.records import plain, to_json

from .outputs import staged_dir
from .sections.bound import BackgroundCompare, bound_section
from .sections.consensus import DEMO_SWEEP, consensus_section
from .sections.diagnosis import diagnosis_section
from .sections.fem import fem_section
from .sections.validation import validation_section

# Time budget per section [s] on the 2-core machine (printed in the index beside the time taken)
# (targets on an idle machine; the bound's child runs beside the serial sections, so the
# sections do not sum to the total. The diagnosis takes ~31 s alone and ~33 s beside the
# bound's child, its fits one after another; docs/performance.md, "Studies")
BUDGET_S = {"validation": 40, "consensus": 150, "demo": 20, "diagnosis": 45, "fem": 90,
            "bound": 60, "total": 300}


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
                  f"{crec.seconds_both_laws:.1f} s, the rest alpha sweep, robustness, "
                  "figures, renders",
                  _budget_line("diagnosis", t_dia),
                  _budget_line("bound", t_bnd) + " (waited for after the diagnosis; the "
                  "CI subset ran in the background from the start"
                  + (f", {bg.seconds:.0f} s in all" if bg is not None and bg.seconds else "")
                  + "; cold: 7 FEM runs at h = 2 mm, cached: the folds' calibrations only)",
                  _budget_line("fem", t_fem) + " (from the cache the bound run filled)",
                  _budget_line("demo", t_demo), _budget_line("total", total), ""]
        summary = {
            "validation": {w: {k: getattr(vrec.variants.by_weighting[w], k) for k in (
                "inflate_excess", "deflate_excess", "average_up_during_inflation",
                "average_down_after_deflation", "facing_sensor_rises", "others_flat_or_fall")}
                for w in ("linear", "unweighted", "local")},
            "paper_ratio_comparison": vrec.paper_ratio_comparison.to_dict(),
            "consensus_claims": crec.claims.to_dict(),
            "consensus": {law: {k: getattr(crec.laws[law], k) for k in (
                "iterations", "seconds", "initial_disagreement", "final_disagreement",
                "initial_bend", "final_bend", "iterations_to_half_disagreement")}
                for law in consensus.LAWS},
            "alpha_crit": {law: {"predicted": crec.alpha_sweep.laws[law].alpha_crit_predicted,
                                 "observed": plain(crec.alpha_sweep.laws[law]
                                                   .alpha_crit_observed)}
                           for law in consensus.LAWS} if crec.alpha_sweep is not None else None,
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
