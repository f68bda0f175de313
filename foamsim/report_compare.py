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


def headline_text(rec: dict) -> str:
    """One line: the bound's headline figures of a compare.json record."""
    w, hl = rec["bound"]["withheld"], rec["output_headline"]
    rel = "n/a" if hl["rms_relative"] is None else f"{hl['rms_relative']:.1%}"
    return (f"normal squeeze error max {w['squeeze_force']['max']:.3g} N (worst fold "
            f"`{w['squeeze_force']['worst_fold']}`), stretch term {w['stretch_force']['max']:.3g} "
            f"N, membrane strain {w['membrane_strain']['max']:.3g}; Eq. (1) output "
            f"({hl['compression']}, A = {hl['A']:g}) RMS {hl['rms']:.3g} ({rel} of the FEM "
            f"output's RMS)")


def markdown(res: dict) -> str:
    b = res["bound"]
    hl = res["output_headline"]
    L = ["# Spring model vs FEM reference: error at the sensor nodes", ""]
    sq, st = b["withheld"]["squeeze_force"], b["withheld"]["stretch_force"]
    L += [f"**Bound (leave-one-family-out, max over {len(res['folds'])} folds; subset "
          f"`{res['subset']}`):** normal squeeze error max {_f(sq['max'])} N (RMS "
          f"{_f(sq['rms'])} N); stretch-term error max {_f(st['max'])} N (RMS {_f(st['rms'])} N); "
          f"Eq. (1) output at the default reading ({hl['compression']}, A = {hl['A']:g}) RMS "
          f"{_f(hl['rms'])} ({_f(hl['rms_relative'], '.1%')} of the FEM output's RMS), max "
          f"{_f(hl['max'])}. A is not fitted (`A_fitted`: {res['A_fitted']}); the FEM's level -> "
          f"gas map is `{res['gas_map']}`.", ""]
    L += ["## Families and folds", "",
          "Families: " + ", ".join(f"`{k}` ({len(v)})" for k, v in res["families"].items()) + ".",
          "Each fold calibrates k_internal_min/max on the other families (k_membrane from the "
          "FEM membrane pull), ranks the error sources and picks the extension on that "
          "calibration set, and measures on the family it left out.", "",
          "| withheld family | configs | k_i min / max | squeeze max [N] | stretch max [N] | "
          "membrane strain max | output rms | extension |", "|---|---|---|---|---|---|---|---|"]
    for f in res["folds"]:
        p, fb = f["calibrated_parameters"], f["bound"]
        L.append(f"| {f['withheld_family']} | {len(f['withheld_configs'])} | "
                 f"{_f(p['k_internal_min'])} / {_f(p['k_internal_max'])} | "
                 f"{_f(fb['squeeze_force']['max'])} | {_f(fb['stretch_force']['max'])} | "
                 f"{_f(fb['membrane_strain']['max'])} | {_f(fb['output']['rms'])} | "
                 f"`{f['extension']['name']}` |")
    L += ["", "Nearest calibration configuration of each withheld one (same layout; max level "
          "difference over the modules):", ""]
    for f in res["folds"]:
        near = ", ".join(f"`{i}` -> `{v['config']}` ({_f(v['max_level_difference'], '.2f')})"
                         for i, v in f["nearest_calibration"].items())
        L.append(f"- {f['withheld_family']}: {near}")
    L += ["", "## Withheld error per quantity", "",
          "Max over folds (the published bound), the folds pooled, and the uncalibrated models "
          "on every configuration:", ""]
    L += _stats_table(b, [("bound (max over folds)", "withheld"), ("pooled", "withheld_pooled"),
                          ("defaults", "uncalibrated"), ("load cell", "uncalibrated_loadcell")])
    L += ["", "Per sensor class (pooled withheld; max / rms, n):", "",
          "| quantity | " + " | ".join(CLASSES) + " |", "|---|" + "---|" * len(CLASSES)]
    for q in QUANTITIES:
        bc = b["withheld_pooled"][q]["by_class"]
        L.append(f"| {q} | " + " | ".join(
            f"{_f(bc[c]['max'])} / {_f(bc[c]['rms'])} ({bc[c]['n']})" for c in CLASSES) + " |")
    L += ["", "## Eq. (1) output against A, every reading", "",
          "FEM side: |stretch| + A max(squeeze, 0). Withheld sensors of every fold; RMS / RMS of "
          "the FEM output:", "", "| A | " + " | ".join(res["output_error_by_A"]) + " |",
          "|---|" + "---|" * len(res["output_error_by_A"])]
    modes = list(res["output_error_by_A"])
    A = res["output_error_by_A"][modes[0]]["A"]
    for k, a in enumerate(A):
        if k % 5 == 0 or abs(a - hl["A"]) < 1e-9:
            L.append(f"| {a:g} | " + " | ".join(
                _f(res["output_error_by_A"][m]["rms_relative"][k], ".1%") for m in modes) + " |")
    for title, key in (("module level", "by_level"),
                       ("neighbour level minus module level", "by_level_difference")):
        L += ["", f"Against {title} (pooled withheld; squeeze and membrane strain RMS / max, n):",
              "", "| bin | squeeze_force | membrane_strain |", "|---|---|---|"]
        for bo, bs in zip(res[key].get("squeeze_force", []), res[key].get("membrane_strain", [])):
            L.append(f"| [{bo['lo']}, {bo['hi']}) | {_f(bo['rms'])} / {_f(bo['max'])} "
                     f"({bo['n']}) | {_f(bs['rms'])} / {_f(bs['max'])} ({bs['n']}) |")
    d = res["fem_discretisation_error"]
    L += ["", "## FEM discretisation error", "",
          f"Estimated at h = {d['h']} mm from h and h/2 on `{d['config']}` (Richardson, observed "
          f"order {_f(d['order'])}). {d.get('note', '')}", ""]
    if "quantities" in d:
        L += ["| quantity | discretisation error (max) | bound | ratio | < 1/5? |",
              "|---|---|---|---|---|"]
        for q, v in d["quantities"].items():
            L.append(f"| {q} | {_f(v['max'])} | {_f(v['bound_max'])} | "
                     f"{_f(v['ratio_to_bound'], '.3f')} | {'yes' if v['below_fifth'] else '**no**'} |")
    w = d.get("worst_sleeved", {"status": "not run"})
    L += ["", "### Where it is largest: the worst sleeved configuration at h, h/2, h/4", ""]
    if w["status"] != "embedded":
        L.append(f"Not in this run: {w['status']} (`{w.get('command', '')}`).")
    else:
        hv = ", ".join(f"{x:g}" for x in w["configuration"]["h_values"])
        L += [f"`{w['configuration']['id']}` at h = {hv} mm ({w['method']}):", "",
              "| quantity | observed order | error at h (max) | bound | ratio | < 1/5? |",
              "|---|---|---|---|---|---|"]
        for q, v in w["quantities"].items():
            bf = v["below_fifth"]
            L.append(f"| {q} | {_f(v['observed_order'], '.2f')} | "
                     f"{_f(v['error_at_h']) if v['error_at_h'] is not None else 'none (not asymptotic)'}"
                     f" | {_f(v['bound_max'])} | {_f(v['ratio_to_bound'], '.3f')} | "
                     f"{'-' if bf is None else 'yes' if bf else '**no**'} |")
    L += ["", "## Where the gap lies", "", res["largest_sources_note"] + ":", ""]
    for k, src in enumerate(res["largest_sources"], 1):
        sb = src["errors"].get("squeeze_force", {})
        L.append(f"{k}. **{src['name']}**: {src['description']}; {src['share_of_sq_error']:.0%} of "
                 f"the squared error, mean {src['mean_sq_error_ratio']:.2f} x the average; squeeze "
                 f"RMS {_f(sb.get('rms'))} vs {_f(sb.get('rms_all'))} N overall; worst in "
                 + ", ".join(f"`{c}`" for c in src["worst_configs"]) + ".")
    e = res["extension"]
    L += ["", f"## Extension ({e['name']})", "",
          "Chosen and fitted inside each fold on its calibration set: "
          + ", ".join(f"{k}: `{v}`" for k, v in e["per_fold"].items()) + ".", "",
          "| quantity | pooled withheld RMS before | after | change | max before | after |",
          "|---|---|---|---|---|---|"]
    for q in QUANTITIES:
        bf, af = e["withheld_before"][q], e["withheld_after"][q]
        L.append(f"| {q} | {_f(bf['rms'])} | {_f(af['rms'])} | {_f(e['rms_change'][q], '+.1%')} "
                 f"| {_f(bf['max'])} | {_f(af['max'])} |")
    L += ["", "## Figures", ""]
    for f in res.get("files", []):
        if f.endswith(".png"):
            L.append(f"![{f}]({f})")
    L += ["", "## Reading these numbers", "",
          "- FEM side: no fitted parameter and no spring-model input; the level is the "
          "hardware's radius r(s) (docs/fem.md). Spring side: positions, strains and forces "
          "of the network.",
          "- `squeeze_force`: the normal force transmitted through the sensor between the module "
          "and its neighbour or the sleeve, compression positive (0 at the spring model's free "
          "sensors; the FEM's patch, arc and sleeve contact).",
          "- `stretch_force`: Eq. (1)'s stretch vector on both sides (membrane tension / hoop "
          "force); the error is the length of the vector difference.",
          "- `internal_force` pairs the spring model's internal-spring compression with the FEM's "
          "patch force at attached sensors; the internal spring also carries the inflation load "
          "(the FEM's gas pressure), so this error is large by construction.",
          f"- Wall time {res['seconds']:.0f} s; FEM runs computed this time: "
          f"{len(res['fem']['computed'])}, from cache: {len(res['fem']['cached'])}.", ""]
    return "\n".join(L) + "\n"
