"""Strain consensus on the 209-module sheet (paper Sec. V, Fig. 5): the main job's sweep
grid and the section."""
from __future__ import annotations

import dataclasses

from .text import fmt


def _claim_line(name, c):
    nums = ", ".join(f"{k} = {fmt(v)}" for k, v in c.to_dict().items()
                     if k not in ("value", "meaning"))
    return f"- **{name}**: {c.value}" + (f" ({nums})" if nums else "")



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
    from ..figures_consensus import summary_lines
    lines = ["## Strain consensus on the 209-module sheet (paper Sec. V, Fig. 5)", "",
             f"Sheet {rec.layout} initialised bent; alpha = {rec.alpha} level per sensor "
             f"unit; eps* = {rec.eps_star:.4f} (final mean strain of the communication run). "
             "Stop: disagreement (sd of module strain) < 1 % of initial, or "
             f"{rec.stop_rule.max_iterations} iterations. Bend: mean total turning of "
             "the row centre lines (docs/experiments.md).", "",
             *summary_lines(rec), "",
             f"Both laws together: {rec.seconds_both_laws:.2f} s (target <= 30 s).", ""]
    for law in LAWS:
        lines.append(f"Claims, {law}:")
        lines.append("")
        cl = rec.laws[law].claims
        for f in dataclasses.fields(cl):
            if getattr(cl, f.name) is not None:
                lines.append(_claim_line(f.name, getattr(cl, f.name)))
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
    if rec.alpha_sweep is not None:
        sw = rec.alpha_sweep
        lines += ["### Effect of alpha (linearised bound vs observed)", "",
                  f"Grid: alpha = {', '.join(f'{a:g}' for a in sw.alphas)}"
                  f" (the main job's subset, runs from bent capped at "
                  f"{sw.max_iterations} iterations; `foamsim consensus` "
                  "sweeps 15 values up to 600 iterations, 4 noise levels and 3 stuck counts).",
                  "",
                  "| law | predicted alpha_crit (rho(T) = 1) | observed local crossing | "
                  "largest alpha reaching 1 % from bent | smallest alpha failing |",
                  "|---|---|---|---|---|"]
        for law in LAWS:
            d = sw.laws[law]
            oc = d.alpha_crit_observed
            lines.append(f"| {law} | {d.alpha_crit_predicted:.4g} | "
                         f"{fmt(oc.alpha) if oc else 'none in grid'} | "
                         f"{d.largest_alpha_converging_from_bent} | "
                         f"{d.smallest_alpha_failing_from_bent} |")
        lines.append("")
        mc = sw.magnitude_mode_check
        if mc:
            lines += [f"Same test in `{mc.compression}` compression mode ({mc.law} law, "
                      f"eps* = {mc.eps_star:.3f}): predicted alpha_crit = "
                      f"{mc.alpha_crit_predicted:.4g}; observed local growth at "
                      + ", ".join(f"{r.factor:g} x: {fmt(r.observed_local_rate)} "
                                  f"(predicted {r.predicted_spectral_radius:.3f})"
                                  for r in mc.runs)
                      + f"; prediction and observation agree on stability: {mc.all_agree}.",
                      ""]
    if rec.robustness is not None:
        lines += ["### Robustness", "", "| law | case | iterations | stop | final disagreement "
                  "/ initial | final bend [deg] | steps out of regime | solver retries |",
                  "|---|---|---|---|---|---|---|---|"]
        for law in LAWS:
            rb = rec.robustness.laws[law]
            cl = rb.clean
            lines.append(f"| {law} | clean | {cl.iterations} | stop rule | "
                         f"{cl.final_disagreement_over_initial:.4f} | "
                         f"{cl.final_bend:+.3f} | {rec.laws[law].steps_out_of_regime} | "
                         f"{rec.laws[law].solver_retries} |")
            for r in rb.runs:
                lines.append(f"| {law} | {r.kind} {r.value} | {r.iterations} | "
                             f"{r.stop_reason} | {r.final_disagreement_over_initial:.4f} | "
                             f"{r.final_bend:+.3f} | {r.steps_out_of_regime} | "
                             f"{r.solver_retries} |")
        rob = rec.robustness
        lines += ["", f"Stuck module ids: {rob.stuck_modules} "
                  f"(seed {rob.seed}); noise: {rob.noise_unit}.",
                  ""]
    lines += [f"Data: `{prefix}consensus.json`.", ""]
    return lines
