"""Uncertainty of the FEM reference itself.

The bound measures the spring model against the FEM, so every FEM input that is assumed
rather than known (docs/fem.md) is an uncertainty of the reference. On three configurations
(``CONFIG_IDS``: a uniform one, one with neighbours differing by >= 0.5, a sleeved one) each
assumed input is moved over a stated range (``VARIANTS``) and every compared quantity
(``quantities.QUANTITIES``, at every sensor) is compared with the same configuration's base
solve: the change is max |Q_variant - Q_base| over the sensors (the length of the difference
for vectors), as in the bound's metrics. The gas amount is re-derived for every material and
wall (the level stays the hardware radius), so a changed input changes the gas, not the level.

- Near incompressibility: P2 displacements at nu 0.45 (the reference), 0.46 and 0.465; the
  incompressible limit is extrapolated in x = (1 - 2 nu) / (1 + nu) (= 2 mu / 3 K, the
  compressibility) to x = 0 by the least-squares line through the three (a quantity of a
  nearly incompressible solid is smooth in 1/K; the fit's largest residual is reported, so a
  reader sees whether the line holds). nu >= 0.47 cannot be run today: the gas derivation's
  ring solve (``fem_reference.axisym``, a uniform-stretch first guess) fails at s >= 0.8.
- The sensor-strain definition (sector average vs outer-surface stretch) needs no solve: the
  base record holds both.
- The penalty stiffness applies only where contact is active (sleeved; unsleeved only if the
  membranes would overlap); elsewhere its variants are "not applicable".
- The wall variants are meshed at h = 1.5 mm (the mesh size may not exceed the wall) and
  compared with a base at the same h.

Each solve is a fresh process (``python -m studies.uncertainty_job SPEC OUT``, the
FEM sweep's ``fem_task``) run as a Dask task; results are cached by (configuration, variant,
h, FEM code version, the job's source).

What this cannot see: inputs not listed (the neo-Hookean form itself, plane strain: see the
3D check), interactions between inputs (one at a time), and ranges other than the stated ones.
The study runs at h = 2 mm (the bound at 1 mm): a change between two solves at one h carries
much less discretisation error than either solve.
"""
from __future__ import annotations

import hashlib
import importlib.util
import json
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .metrics import entry_errors
from .quantities import QUANTITIES, fem_quantities

CONFIG_IDS = ("uniform_0.5", "unequal_centre_high", "unequal_pair_sleeve")
H = 2.0           # [mm] mesh size of the study
H_WALL = 1.5      # [mm] mesh size of the wall variants and their base (h <= wall)
JOB = "studies.uncertainty_job"   # one solve's process entry point (the module run with -m)


@dataclass(frozen=True)
class Variant:
    """One FEM input moved from its reference value (one at a time).

    input : the FEM input (a row of docs/fem.md); label : the variant, e.g. "nu 0.49";
    material / fabric / mesh : (field, value) pairs for ``Material``, ``SleeveFabric`` and the
    mesh spec; kappa_factor : penalty stiffness / its reference; h : mesh size if not ``H``;
    sleeve_only : meaningful only with a sleeve."""
    input: str
    label: str
    material: tuple = ()
    fabric: tuple = ()
    mesh: tuple = ()
    kappa_factor: float = 1.0
    h: float | None = None
    sleeve_only: bool = False

    @property
    def base_label(self) -> str:
        """The solve this variant is compared with."""
        return "base h 1.5" if self.h == H_WALL else "base"


# Ranges [assumed]: nu toward incompressible; fabric stiffness k_f x0.5 / x1.5; wall 2 mm
# +-25 %; patch (magnets in silicone) modulus x0.3 / x3 and width 4 mm -> 3 / 5 mm; membrane gap
# at a contact 1 mm -> 0.5 / 1.5 mm; sleeve fabric modulus x0.5 / x2, thickness 1 mm -> 0.75 /
# 1.5 mm, rest perimeter -+3 %; penalty stiffness x0.1 / x10.
VARIANTS = (
    Variant("base", "base"),
    Variant("base", "base h 1.5", h=H_WALL),
    Variant("nu", "nu 0.46", material=(("nu", 0.46),)),
    Variant("nu", "nu 0.465", material=(("nu", 0.465),)),
    Variant("fabric_k_f", "k_f x0.5", material=(("k_f", 0.05),)),
    Variant("fabric_k_f", "k_f x1.5", material=(("k_f", 0.15),)),
    Variant("wall", "wall 1.5 mm", mesh=(("wall", 1.5),), h=H_WALL),
    Variant("wall", "wall 2.5 mm", mesh=(("wall", 2.5),), h=H_WALL),
    Variant("patch_modulus", "patch modulus x0.3", material=(("patch_factor", 3.0),)),
    Variant("patch_modulus", "patch modulus x3", material=(("patch_factor", 30.0),)),
    Variant("patch_width", "patch width 3 mm", mesh=(("patch_width", 3.0),)),
    Variant("patch_width", "patch width 5 mm", mesh=(("patch_width", 5.0),)),
    Variant("gap", "gap 0.5 mm", mesh=(("gap", 0.5),)),
    Variant("gap", "gap 1.5 mm", mesh=(("gap", 1.5),)),
    Variant("sleeve_modulus", "sleeve modulus x0.5", fabric=(("mu", 0.025),), sleeve_only=True),
    Variant("sleeve_modulus", "sleeve modulus x2", fabric=(("mu", 0.1),), sleeve_only=True),
    Variant("sleeve_thickness", "sleeve thickness 0.75 mm", mesh=(("sleeve_thickness", 0.75),),
            sleeve_only=True),
    Variant("sleeve_thickness", "sleeve thickness 1.5 mm", mesh=(("sleeve_thickness", 1.5),),
            sleeve_only=True),
    Variant("sleeve_rest_perimeter", "sleeve rest perimeter x0.97",
            fabric=(("rest_factor", 0.97),), sleeve_only=True),
    Variant("sleeve_rest_perimeter", "sleeve rest perimeter x1.03",
            fabric=(("rest_factor", 1.03),), sleeve_only=True),
    Variant("penalty", "penalty x0.1", kappa_factor=0.1),
    Variant("penalty", "penalty x10", kappa_factor=10.0),
)
NU_REF, NU_STEPS = 0.45, (("nu 0.46", 0.46), ("nu 0.465", 0.465))


def compressibility(nu) -> float:
    """x = (1 - 2 nu) / (1 + nu) = 2 mu / (3 K): 0 for an incompressible solid."""
    return (1.0 - 2.0 * nu) / (1.0 + nu)


def variants_for(config) -> list[Variant]:
    return [v for v in VARIANTS if config.sleeve or not v.sleeve_only]


def source_hash() -> str:
    """Of the job that makes one solve (``JOB``): a cached solve is reused as long as the FEM
    code and the job are unchanged; this file's analysis can change."""
    return hashlib.sha256(Path(importlib.util.find_spec(JOB).origin).read_bytes()).hexdigest()[:16]


def job_key(config, variant: Variant, version: str) -> str:
    blob = json.dumps({"config": asdict(config), "variant": asdict(variant), "h": H,
                       "fem": version, "study": source_hash()}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


# -- the study ------------------------------------------------------------------------------

def run_study(configs, *, cache_dir: Path, workers: int = 2, scheduler=None, progress=None,
              timeout: float = 3600.0) -> dict:
    """FEM records {config id: {variant label: record}} (cached) and the failures."""
    from comparisons.tasks import cluster, map_tasks
    from .fem_sweep import _write_bytes_atomic, code_version, fem_task
    version = code_version()
    cache = Path(cache_dir) / "reference_uncertainty"
    cache.mkdir(parents=True, exist_ok=True)
    jobs, keys, recs, failed = {}, {}, {}, {}
    for c in configs:
        recs[c.id] = {}
        for v in variants_for(c):
            name = f"{c.id}|{v.label}"
            keys[name] = job_key(c, v, version)
            f = cache / f"{keys[name]}.json"
            if f.exists():
                recs[c.id][v.label] = json.loads(f.read_text())
            else:
                jobs[name] = ({"config": asdict(c), "variant": asdict(v)}, timeout,
                              [sys.executable, "-m", JOB])
    t0, done = time.perf_counter(), [0]

    def store(name, ok, res):
        done[0] += 1
        cid, label = name.split("|")
        if ok and res["error"] is None:
            _write_bytes_atomic(cache / f"{keys[name]}.json", res["json"].encode())
            recs[cid][label] = json.loads(res["json"])
        else:
            failed[name] = res["error"] if ok else res
        if progress is not None:
            progress("reference uncertainty", done[0], len(jobs),
                     f"{name} ({time.perf_counter() - t0:.0f} s)")

    if jobs:
        if progress is not None:
            progress("reference uncertainty", 0, len(jobs),
                     f"{sum(len(r) for r in recs.values())} cached")
        with cluster(min(workers, len(jobs)) if scheduler is None else workers,
                     scheduler) as client:
            map_tasks(client, fem_task, jobs, on_done=store)
    return {"records": recs, "failed": failed, "code_version": version,
            "seconds": time.perf_counter() - t0}


def _max_change(a, b) -> float | None:
    e = np.abs(entry_errors(a, b))
    e = e[~np.isnan(e)]
    return float(e.max()) if len(e) else None


def changes(records: dict, configs, params) -> dict:
    """Per configuration and variant, the max change of every quantity against its base;
    the sensor-definition change; the extrapolated incompressible limit."""
    from spring_model.layout import parse_layout
    from spring_model.network import network_for
    out = {}
    for c in configs:
        net = network_for(parse_layout(c.layout), params, np.array(c.rest_levels()),
                          sleeve=c.sleeve)
        rc = records[c.id]
        qs = {lab: fem_quantities(r, net, params) for lab, r in rc.items()}
        per = {}
        for v in variants_for(c):
            if v.input == "base" or v.label not in qs or v.base_label not in qs:
                continue
            if v.kappa_factor != 1.0 and not rc[v.base_label]["contact"]:
                per[v.label] = {"input": v.input, "applicable": False,
                                "note": "no contact in this configuration"}
                continue
            per[v.label] = {"input": v.input, "applicable": True,
                            "change": {q: _max_change(qs[v.label][q], qs[v.base_label][q])
                                       for q in QUANTITIES}}
        steps = [("base", NU_REF)] + list(NU_STEPS)
        if all(lab in qs for lab, _ in steps):
            x = np.array([compressibility(nu) for _, nu in steps])
            X = np.column_stack([np.ones_like(x), x])
            lim, resid = {}, {}
            for q in QUANTITIES:
                Y = np.stack([np.asarray(qs[lab][q], float) for lab, _ in steps])   # (3, ...)
                coef, *_ = np.linalg.lstsq(X, Y.reshape(3, -1), rcond=None)
                q0 = coef[0].reshape(Y.shape[1:])                      # the line at x = 0
                fit = (X @ coef).reshape(Y.shape)
                lim[q] = _max_change(q0, Y[0])
                resid[q] = _max_change(fit, Y)
            per["nu 0.5 (extrapolated)"] = {
                "input": "nu", "applicable": True, "change": lim, "fit_residual": resid,
                "note": "least-squares line in x = (1 - 2 nu) / (1 + nu) through nu = 0.45, "
                        "0.46, 0.465, at x = 0"}
        if "base" in rc:
            b = np.array([[sn["membrane_strain"] for sn in m["sensors"]]
                          for m in rc["base"]["modules"]])
            sfc = np.array([[sn["surface_strain"] for sn in m["sensors"]]
                            for m in rc["base"]["modules"]])
            d = {q: None for q in QUANTITIES}
            d["membrane_strain"] = float(np.max(np.abs(sfc - b)))
            per["sensor strain: outer-surface stretch"] = {
                "input": "sensor_strain_definition", "applicable": True, "change": d,
                "note": "sector-average membrane strain vs the outer surface's hoop stretch "
                        "over the arc, from the base solve"}
        out[c.id] = per
    return out


def by_input(ch: dict) -> dict:
    """{input: {quantity: {"max": largest change, "where": "config / variant"}}} over the
    configurations and both directions of every input."""
    out = {}
    for cid, per in ch.items():
        for label, r in per.items():
            if not r.get("applicable"):
                continue
            slot = out.setdefault(r["input"], {})
            for q, v in r["change"].items():
                if v is None:
                    continue
                if q not in slot or v > slot[q]["max"]:
                    slot[q] = {"max": v, "where": f"{cid} / {label}"}
    return out


def study_record(configs, sweep: dict, params) -> dict:
    ch = changes(sweep["records"], configs, params)
    fem = {cid: {lab: {k: r.get(k) for k in ("seconds", "dofs", "newton_iterations",
                                              "load_steps", "contact")}
                 for lab, r in recs.items()} for cid, recs in sweep["records"].items()}
    return {"configurations": [asdict(c) for c in configs], "h": H, "h_wall": H_WALL,
            "variants": [asdict(v) for v in VARIANTS], "code_version": sweep["code_version"],
            "study_version": source_hash(), "changes": ch, "by_input": by_input(ch),
            "failed": sweep["failed"], "fem_runs": fem, "seconds": sweep["seconds"],
            "method": "one input at a time over its stated range; change = max over sensors "
                      "of |Q_variant - Q_base| (vector length for vectors), base at the "
                      "same h", "quantities": list(QUANTITIES)}


def embed(rec: dict | None, withheld: dict, code_version: str, command: str) -> dict:
    """The committed study beside a bound: per quantity the largest change and the inputs
    that move it by more than a fifth of the bound's max (the reference's uncertainties)."""
    if rec is None:
        return {"status": "not run", "command": command}
    if rec.get("code_version") != code_version:
        return {"status": "stale: the FEM code changed since it ran", "command": command}
    per_q = {}
    for q in QUANTITIES:
        b = withheld.get(q, {}).get("max")
        inputs = {i: v[q] for i, v in rec["by_input"].items() if q in v}
        if not inputs:
            continue
        top = max(inputs, key=lambda i: inputs[i]["max"])
        named = sorted((i for i, v in inputs.items() if b and v["max"] > b / 5),
                       key=lambda i: -inputs[i]["max"])
        per_q[q] = {"bound_max": b, "largest": inputs[top]["max"], "largest_input": top,
                    "where": inputs[top]["where"], "ratio_to_bound":
                    inputs[top]["max"] / b if b else None,
                    "uncertain_inputs": [{"input": i, "change": inputs[i]["max"],
                                          "where": inputs[i]["where"]} for i in named]}
    return {"status": "embedded", "command": command, "h": rec["h"],
            "configurations": [c["id"] for c in rec["configurations"]],
            "quantities": per_q, "failed": rec.get("failed", {}),
            "rule": "an input that moves a quantity by more than a fifth of its bound (max) "
                    "is named as an uncertainty of the reference"}
