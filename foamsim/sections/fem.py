"""The FEM reference on one configuration, read from the shared result cache."""
from __future__ import annotations

from .bound import BOUND_CASE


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
        from ..render import render_fem_sensors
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
