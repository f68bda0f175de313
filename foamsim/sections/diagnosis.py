"""One sim-to-real diagnosis on synthetic data with a wrong base: the case and the section."""
from __future__ import annotations

from spring_model.records import to_json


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
    from ..figures_diagnosis import plot_channels, plot_localisation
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
    rms = rec.localisation["residual_rms"]
    where = max(((ch, w, v) for ch, row in rms.items() for w, v in row.items() if v is not None),
                key=lambda r: r[2])
    h, g, b = rec.heldout, rec.gaps, truth["base_params"]
    rp = rec.refitted_parameters
    true_base = ", ".join(f"{n} x{f:.3g}" for n, f in b["factors"].items())
    pw, bm, gs = g.parameters.where, g.base_mismatch, g.structural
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
             f"- **which parameters**: {rp.summary} (truth: {true_base}, compression "
             f"{b['compression']})",
             f"- **which effect**: {rec.verdict} (truth: {', '.join(truth['effects'])})",
             f"- **how far**: held-out residual RMS {h.base_rms:.3g} -> {h.final_rms:.3g} "
             f"% of R0 (noise floor {rec.noise_floor.rms_pct_of_R0:.3g} % of R0); "
             f"without the refitted parameters {g.parameters.heldout_rms_without:.3g}, "
             f"without the effects {g.effects.heldout_rms_without:.3g}",
             "- **quasi-static structural term** (a per-channel function of the active "
             "level): " + (f"accepted, held-out RMS {gs.heldout_rms_without:.3g} -> "
                           f"{gs.heldout_rms_final:.3g} % of R0 with it"
                           if gs.term_accepted else "not accepted"),
             f"- **structural remainder**: {rec.structural['finding']}"]
    lines += [f"- step {i + 1}: {x}" for i, x in enumerate(h.shrinkage)]
    lines += [""]
    for f in figs:
        lines += [f"![{f}](diagnosis/{f})", ""]
    lines += ["Data: `diagnosis/diagnosis.json`, `diagnosis/data_synthetic.csv`, "
              "`diagnosis/truth.json`.", ""]
    summary = {"truth": list(truth["effects"]), "verdict": rec.verdict,
               "selected_effects": rec.selected_effects,
               "refitted_parameters": rp.selected, "true_base": b,
               "structural": rec.structural["finding"],
               "where": {"channel": where[0], "window": where[1], "rms_pct_of_R0": where[2]},
               "heldout_rms": [h.base_rms, h.final_rms]}
    return lines, summary
