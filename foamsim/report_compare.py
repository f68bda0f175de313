"""The Markdown report of ``foamsim compare`` (a pure function of compare.json's content)."""
from __future__ import annotations

from comparisons.bound.quantities import CLASSES, QUANTITIES, UNITS


def _f(v, spec=".3g"):
    return "n/a" if v is None else format(v, spec)


def _stats_table(bound: dict, keys) -> list:
    rows = ["| quantity [unit] | " + " | ".join(f"{k} max / p95 / rms" for k, _ in keys) + " |",
            "|---|" + "---|" * len(keys)]
    for q in QUANTITIES:
        cells = []
        for _, key in keys:
            st = bound[key][q]
            cells.append(f"{_f(st['max'])} / {_f(st['p95'])} / {_f(st['rms'])}")
        rows.append(f"| {q} [{UNITS[q]}] | " + " | ".join(cells) + " |")
    return rows


def markdown(res: dict) -> str:
    b = res["bound"]
    cp = res["calibrated_parameters"]
    L = ["# Spring model vs FEM reference: error at the sensor nodes", ""]
    o = b["withheld"]["output"]
    s = b["withheld"]["membrane_strain"]
    L += [f"**Bound (withheld set, calibrated spring model):** Eq. (1) output error max "
          f"{_f(o['max'])}, p95 {_f(o['p95'])}, RMS {_f(o['rms'])} "
          f"({_f(o.get('rms_relative'), '.1%')} of the FEM output's RMS); membrane strain max "
          f"{_f(s['max'])}, RMS {_f(s['rms'])} ({len(res['withheld_configs'])} withheld "
          f"configurations, subset `{res['subset']}`).", ""]
    L += ["## Envelope and split", "",
          "Families: " + ", ".join(f"`{k}` ({len(v)})" for k, v in res["families"].items()) + ".",
          f"Split rule: `{res['split_rule']}`.", "",
          "Calibration: " + ", ".join(res["calibration_configs"]), "",
          "Withheld: " + ", ".join(res["withheld_configs"]), ""]
    L += ["## Parameters", "",
          "| model | k_membrane | k_internal_min | k_internal_max | A | scale |",
          "|---|---|---|---|---|---|"]
    for name, p in (("calibrated", cp),
                    ("calibrated, A fixed", res["calibrated_A_fixed_parameters"]),
                    ("defaults", res["uncalibrated_parameters"]["defaults"]),
                    ("load cell", res["uncalibrated_parameters"]["loadcell"])):
        L.append(f"| {name} | {_f(p['k_membrane'])} | {_f(p['k_internal_min'])} | "
                 f"{_f(p['k_internal_max'])} | {_f(p['A'])} | {_f(p['scale'])} |")
    L += ["", f"k_membrane: {cp['k_membrane_source']}. Fitted on the calibration configurations "
          f"only, quantities {', '.join(cp['fitted_quantities'])} (each error divided by its "
          f"reference RMS); {cp['nfev']} evaluations, success {cp['success']}.", ""]
    L += ["## Withheld error per quantity", ""]
    L += _stats_table(b, [("calibrated", "withheld"), ("A fixed", "withheld_A_fixed"),
                          ("defaults", "uncalibrated"),
                          ("load cell", "uncalibrated_loadcell"),
                          ("calibrated, calibration set", "calibration_set")])
    L += ["", "Per sensor class (calibrated, withheld; max / rms, n):", "",
          "| quantity | " + " | ".join(CLASSES) + " |", "|---|" + "---|" * len(CLASSES)]
    for q in QUANTITIES:
        bc = b["withheld"][q]["by_class"]
        L.append(f"| {q} | " + " | ".join(
            f"{_f(bc[c]['max'])} / {_f(bc[c]['rms'])} ({bc[c]['n']})" for c in CLASSES) + " |")
    for title, key in (("module level", "by_level"),
                       ("neighbour level minus module level", "by_level_difference")):
        L += ["", f"Against {title} (calibrated, withheld; output and membrane strain RMS / max, n):",
              "", "| bin | output | membrane_strain |", "|---|---|---|"]
        for bo, bs in zip(res[key].get("output", []), res[key].get("membrane_strain", [])):
            L.append(f"| [{bo['lo']}, {bo['hi']}) | {_f(bo['rms'])} / {_f(bo['max'])} "
                     f"({bo['n']}) | {_f(bs['rms'])} / {_f(bs['max'])} ({bs['n']}) |")
    d = res["fem_discretisation_error"]
    L += ["", "## FEM discretisation error", "",
          f"Estimated at h = {d['h']} mm from h and h/2 on `{d['config']}` (Richardson, observed "
          f"order {_f(d['order'])}); the refinement study's membrane-strain estimate at h: "
          f"{_f(d['study']['membrane_strain_abs'])}.", ""]
    if "quantities" in d:
        L += ["| quantity | discretisation error (max) | bound (withheld max) | ratio | < 1/5? |",
              "|---|---|---|---|---|"]
        for q, v in d["quantities"].items():
            L.append(f"| {q} | {_f(v['max'])} | {_f(v['bound_max'])} | "
                     f"{_f(v['ratio_to_bound'], '.3f')} | {'yes' if v['below_fifth'] else '**no**'} |")
        L += ["", "All below a fifth of the bound: " +
              ("yes." if d["all_below_fifth"] else "**no** (see the rows marked no).")]
    L += ["", "## Where the gap lies", "",
          "Sources ranked by excess normalised squared error (sum over the category's sensors "
          "of e^2 minus the mean, e = error / reference RMS, averaged over membrane strain, hoop "
          "force, contact force and output), over all configurations (calibrated model; "
          "in-sample for the calibration ones):", ""]
    for k, src in enumerate(res["largest_sources"], 1):
        ob = src["errors"].get("output", {})
        L.append(f"{k}. **{src['name']}**: {src['description']}; {src['share_of_sq_error']:.0%} of "
                 f"the squared error, mean {src['mean_sq_error_ratio']:.2f} x the average; output "
                 f"RMS {_f(ob.get('rms'))} vs {_f(ob.get('rms_all'))} overall; worst in "
                 + ", ".join(f"`{c}`" for c in src["worst_configs"]) + ".")
    e = res["extension"]
    L += ["", f"## Extension: `{e['name']}`", "", e["description"] + ".",
          "Fitted: " + ", ".join(f"{k} = {_f(v)}" for k, v in e["parameters"].items()
                                  if isinstance(v, float)) + ".", "",
          "| quantity | withheld RMS before | after | change | max before | after |",
          "|---|---|---|---|---|---|"]
    for q in QUANTITIES:
        bf, af = e["withheld_before"][q], e["withheld_after"][q]
        L.append(f"| {q} | {_f(bf['rms'])} | {_f(af['rms'])} | {_f(e['rms_change'][q], '+.1%')} "
                 f"| {_f(bf['max'])} | {_f(af['max'])} |")
    es = e.get("on_its_source") or {}
    if es.get("source"):
        L += ["", f"On its target source `{es['source']}` (withheld sensors in that category, "
              "RMS before -> after):", ""]
        for q in ("membrane_strain", "hoop_force", "contact_force", "output"):
            bq, aq = (es["before"] or {}).get(q), (es["after"] or {}).get(q)
            if bq and aq:
                L.append(f"- {q}: {_f(bq['rms'])} -> {_f(aq['rms'])} (max {_f(bq['max'])} -> "
                         f"{_f(aq['max'])})")
    L += ["", "Other candidates (withheld RMS after, same calibration):", ""]
    for n, c in res.get("extension_candidates", {}).items():
        L.append(f"- `{n}`: " + ", ".join(f"{q} {_f(c['withheld_after'][q]['rms'])}"
                                          for q in ("membrane_strain", "hoop_force",
                                                    "contact_force", "output")))
    L += ["", "## Figures", ""]
    for f in res.get("files", []):
        if f.endswith(".png"):
            L.append(f"![{f}]({f})")
    L += ["", "## Reading these numbers", "",
          "- FEM side: no fitted parameter; the level enters through the FEM's frozen "
          "level-to-gas table. Spring side: positions, strains and forces of the network.",
          "- `internal_force` pairs the spring model's internal-spring compression with the FEM's "
          "contact force at attached sensors, as the issue asks; the internal spring also carries "
          "the inflation load (the FEM's gas pressure), so this error is large by construction.",
          "- `output`: the FEM side is Eq. (1) on FEM forces (edge tension = mean hoop force of "
          "the two arcs; compression = A |contact force|). In `vector` mode the spring model's "
          "compression term is the imbalance of two internal-spring forces, not a squeeze.",
          f"- Wall time {res['seconds']:.0f} s; FEM runs computed this time: "
          f"{len(res['fem']['computed'])}, from cache: {len(res['fem']['cached'])}.", ""]
    return "\n".join(L) + "\n"
