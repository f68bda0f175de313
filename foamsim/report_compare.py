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
    model = res.get("model", "spring")
    fitted = res["calibrated_parameters"]["fitted"]
    L = [f"# {model.capitalize()} model vs FEM reference: error at the sensor nodes", ""]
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
          f"Each fold calibrates {' and '.join(fitted)} on the other families ("
          + ("k_membrane from the FEM membrane pull as the start" if model == "pneumatic" else
             "k_membrane from the FEM membrane pull")
          + "), ranks the error sources and picks the extension on that "
          "calibration set, and measures on the family it left out.", "",
          f"| withheld family | configs | {' / '.join(fitted)} | squeeze max [N] | "
          "stretch max [N] | membrane strain max | output rms | extension |",
          "|---|---|---|---|---|---|---|---|"]
    for f in res["folds"]:
        p, fb = f["calibrated_parameters"], f["bound"]
        L.append(f"| {f['withheld_family']} | {len(f['withheld_configs'])} | "
                 + " / ".join(_f(p[k]) for k in fitted) + " | "
                 f"{_f(fb['squeeze_force']['max'])} | {_f(fb['stretch_force']['max'])} | "
                 f"{_f(fb['membrane_strain']['max'])} | {_f(fb['output']['rms'])} | "
                 f"`{f['extension']['name']}` |")
    cp = res["calibrated_parameters"]
    floor = sorted({k for v in cp.get("at_floor", {}).values() for k in v})
    if floor and model == "spring":
        L += ["", f"Fit: {cp['method']}. At the floor k_internal_min = k_membrane (paper Fig. "
              "2e: the membrane's spring constant is below the module's) in the folds "
              + ", ".join(f"`{k}`" for k, v in cp["at_floor"].items() if v)
              + ": there the calibration data would take k_internal_min lower, and the "
              "floor, a hardware fact, sets it."]
    multi = [(f["withheld_family"], cid, m) for f in res["folds"]
             for cid, m in f.get("multistable", {}).items()]
    if multi:
        L += ["", "Configurations with more than one stable state at their fold's calibrated "
              "parameters (seeded perturbed starts, `SpringEvaluator.other_states`; the bound "
              "uses the cold start from the lattice). Energy of the state used / of the others "
              "[N mm] (= marks a copy under a symmetry of the configuration):", ""]
        for fam, cid, m in multi:
            L.append(f"- fold {fam}: `{cid}` {_f(m['energy'], '.1f')} / " + ", ".join(
                ("=" if o["same_energy"] else _f(o["energy"], ".1f"))
                + f" ({_f(o['max_spring_change_mm'], '.2g')} mm)" for o in m["others"]))
    if "profile_factor" in cp:
        L += ["", "How well the calibration data determine the fitted parameters: the factor "
              "by which each can move, the others re-fitted, with the cost within 1 % "
              "(Gauss-Newton profile at the fit, `calibrate.profile_factors`); "
              + (", ".join(f"**{k}**" for k in cp["undetermined"]) + " is not determined by "
                 "the calibration data in at least one fold (" + cp["undetermined_rule"] + "); "
                 "read its fitted values as one point of a flat valley, not as a measurement."
                 if cp["undetermined"] else "every fitted parameter is determined in every fold."),
              "", "| withheld family | " + " | ".join(fitted) + " | evaluations |",
              "|---|" + "---|" * (len(fitted) + 1)]
        for f in res["folds"]:
            pf = f["calibrated_parameters"].get("profile_factor") or {}
            L.append(f"| {f['withheld_family']} | " + " | ".join(
                "unbounded" if pf.get(k, 0) is None else f"x{_f(pf.get(k), '.3g')}"
                for k in fitted)
                + f" | {f['calibrated_parameters']['nfev']} |")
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
                          ("defaults", "uncalibrated")]
                      + ([("load cell", "uncalibrated_loadcell")]
                         if b.get("uncalibrated_loadcell") else []))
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
        hb = w.get("error_at_bound_h", {}).get("h", d["h"])
        L += [f"`{w['configuration']['id']}` at h = {hv} mm ({w['method']}); the error at "
              f"this run's h = {hb:g} mm:", "",
              f"| quantity | observed order | error at h = {hb:g} mm (max) | bound | ratio | "
              "< 1/5? |", "|---|---|---|---|---|---|"]
        for q, v in w["quantities"].items():
            bf = v["below_fifth"]
            e = v.get("error_at_bound_h", v.get("error_at_h"))
            L.append(f"| {q} | {_f(v['observed_order'], '.2f')} | "
                     f"{_f(e) if e is not None else 'none (not asymptotic)'}"
                     f" | {_f(v['bound_max'])} | {_f(v['ratio_to_bound'], '.3f')} | "
                     f"{'-' if bf is None else 'yes' if bf else '**no**'} |")
    L += uncertainty_section(res.get("reference_uncertainty", {"status": "not run"}))
    L += plane_strain_section(res.get("plane_strain_check", {"status": "not run"}))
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
          + ", ".join(f"{k}: `{v}`" for k, v in e["per_fold"].items()) + ".", ""]
    if any("candidates" in f["extension"] for f in res["folds"]):
        names = list(dict.fromkeys(c["name"] for f in res["folds"]
                                   for c in f["extension"].get("candidates", [])))
        L += ["Calibration cost of every candidate fitted in each fold (the candidates that "
              "address the fold's top calibration source; -: not one of them; the lowest is "
              "taken; the base model's for scale):", "",
              "| withheld family | base | " + " | ".join(names) + " | taken |",
              "|---|---|" + "---|" * len(names) + "---|"]
        for f in res["folds"]:
            x = f["extension"]
            costs = {c["name"]: c["calibration_cost"] for c in x.get("candidates", [])}
            L.append(f"| {f['withheld_family']} | {_f(x.get('base_calibration_cost'))} | "
                     + " | ".join(_f(costs[n]) if n in costs else "-" for n in names)
                     + f" | `{x['name']}` |")
        L.append("")
    L += [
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


def uncertainty_section(u: dict) -> list:
    """The reference's own uncertainty (assumed fabric and wall) beside the bound."""
    L = ["", "## Uncertainty of the reference", ""]
    if u["status"] != "embedded":
        return L + [f"Not in this run: {u['status']} (`{u.get('command', '')}`)."]
    L += ["Each assumed FEM input moved over its stated range, one at a time, on "
          + ", ".join(f"`{c}`" for c in u["configurations"]) + f" at h = {u['h']:g} mm "
          f"(`{u['command']}`; ranges in docs/fem.md). {u['rule'][0].upper() + u['rule'][1:]}.",
          "",
          "| quantity | bound (max) | largest change | by | ratio | inputs above bound / 5 |",
          "|---|---|---|---|---|---|"]
    for q, v in u["quantities"].items():
        named = ", ".join(f"{x['input']} ({_f(x['change'])})" for x in v["uncertain_inputs"])
        L.append(f"| {q} | {_f(v['bound_max'])} | {_f(v['largest'])} | {v['largest_input']} "
                 f"(`{v['where']}`) | {_f(v['ratio_to_bound'], '.2f')} | {named or 'none'} |")
    if u.get("failed"):
        L += ["", "Failed solves (not in the table): " + "; ".join(
            f"`{k}`: {m}" for k, m in u["failed"].items())]
    return L


def plane_strain_section(p: dict) -> list:
    """The 3D check of plane strain (compare.embedded_plane_strain)."""
    L = ["", "## Plane strain checked in 3D", ""]
    if p.get("status") == "not run" or not p.get("levels"):
        return L + [f"Not in this run (`{p.get('command', '')}`)."]
    L += [f"One module, 2D plane strain vs 3D (docs/fem.md); status: {p['status']} "
          f"(`{p['command']}`). Squeeze stiffness k(s) [N/mm]:", "",
          "| s | k 2D | k 3D | 3D / 2D |", "|---|---|---|---|"]
    for s, a, b, r in zip(p["levels"], p["k_2d"], p["k_3d"], p["k_3d_over_k_2d"]):
        L.append(f"| {s:g} | {_f(a)} | {_f(b)} | {_f(r, '.2f')} |")
    km3 = ", ".join(f"{m['length']:g} x {m['width']:g} mm: {_f(m['k_m'])}"
                    for m in p.get("k_membrane_3d") or [])
    L += ["", f"Membrane strip k_m [N/mm]: 2D {_f(p['k_membrane_2d']['k_m'])}; 3D {km3}."]
    return L
