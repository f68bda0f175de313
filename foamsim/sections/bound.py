"""How far to trust the spring model: the compare bound's section, its CI subset run in a
child process (``BackgroundCompare``) and the full envelope's committed or cached result."""
from __future__ import annotations

import time
from pathlib import Path

from .text import fmt

CHECKOUT = Path(__file__).resolve().parents[2]
BOUND_CASE = {"subset": "ci", "h": 2.0}   # the coarsest mesh the FEM admits (the wall)
FULL_COMPARE_JSON = "results/compare/compare.json"    # where the full `compare` of docs/compare.md writes
# the committed full-envelope run (docs/compare.md, "Results"): shown when of the current FEM
# code and no newer local run exists
COMMITTED_COMPARE_JSON = str(CHECKOUT / "docs" / "data" / "compare_full" / "compare.json")
# the same run for the pneumatic module model (`foamsim compare --params pneumatic`)
COMMITTED_PNEUMATIC_JSON = str(CHECKOUT / "docs" / "data" / "compare_full_pneumatic"
                               / "compare.json")
SIDE_BY_SIDE = ("radius", "membrane_strain", "hoop_force", "stretch_force", "squeeze_force")


def models_side_by_side(spring: dict, pneumatic: dict) -> list[str]:
    """Both models' full-envelope bounds in one table (withheld max and RMS / FEM RMS, and
    each model's Eq. (1) output error at its parameter file's reading and A)."""
    rows = ["| quantity | spring: max | spring: RMS / FEM RMS | pneumatic: max | "
            "pneumatic: RMS / FEM RMS |", "|---|---|---|---|---|"]
    for q in SIDE_BY_SIDE:
        a, b = spring["bound"]["withheld"][q], pneumatic["bound"]["withheld"][q]
        rows.append(f"| {q} | {fmt(a['max'])} | {fmt(a['rms_relative'])} | "
                    f"{fmt(b['max'])} | {fmt(b['rms_relative'])} |")
    ha, hb = spring["output_headline"], pneumatic["output_headline"]
    rows.append(f"| Eq. (1) output ({ha['compression']} / {hb['compression']}, A = "
                f"{ha['A']:g}) | {fmt(ha['max'])} | {fmt(ha['rms_relative'])} | "
                f"{fmt(hb['max'])} | {fmt(hb['rms_relative'])} |")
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
    from ..report_compare import headline_text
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
        from ..figures_compare import bound_bars, output_by_A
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
            shown = shown.relative_to(CHECKOUT) if shown.is_relative_to(CHECKOUT) else path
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
