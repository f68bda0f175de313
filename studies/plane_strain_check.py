"""Plane strain checked in 3D: the study (``run_study``, ``code_hash``).

The cached command is ``python -m foamsim.plane_strain_check --out FILE.json [--force]
[--quick]``.

Levels are defined by the hardware's mid-height outer radius r(s) = 27 + 23 s mm (paper
Sec. III). At each level, with the same material (``Material()`` defaults):
- 2D: the project's plane-strain ``problem.Model`` (single module, h = 1 mm, plates), its
  gas amount chosen so that the free ring's outer radius is r(s) (the plane-strain ring ODE
  of ``axisym`` gives the gas, the 2D FEM then reports the radius it reaches), then the 2D
  load cell as in ``loadcell`` (penalty 10 N/mm^3, total compression 1..4 mm);
- 3D: ``solid3d`` (clamped rims, rigid core, fixed gas, hoop fabric, eighth model) on two
  meshes, free inflation to r(s) then the same load cell;
- guard: ``solid3d`` in plane-strain mode (u_z = 0, no rims) at the same radii;
- sensitivity (coarse mesh, 3 levels) to the three assumed dimensions;
- k_m: the 2D plane-strain strip (``loadcell.membrane_strip``) and 3D free-edged strips of
  stated sizes, and whether k_m < k_i holds at each level.

The JSON holds {levels, k_2d, k_3d, k_membrane_2d, k_membrane_3d, radius_2d, radius_3d,
assumptions, sensitivity, mesh_sizes, code_hash, ...}. When FILE exists with the current
code_hash the command prints "cached" and exits (``--force`` recomputes). Progress goes
through a callback taking one line of text.
"""
from __future__ import annotations

import hashlib
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

LEVELS = (0.1, 0.25, 0.5, 0.75, 1.0)
SENS_LEVELS = (0.25, 0.5, 1.0)
MAX_COMPRESSION, N_STEPS = 4.0, 4          # the 2D load cell's travel range [mm]
H_2D = 1.0                                 # 2D mesh size [mm] (the 2D reference default)
MESHES = ((2, 12, 8), (3, 18, 14))         # (n_r, n_theta, n_z) of the eighth, coarse / fine
STRIPS_3D = ((27.0, 84.0), (60.0, 20.0))   # (length, width) [mm], thickness = wall
SENSITIVITY = {"rim_spacing": (74.0,), "rim_radius": (24.0, 26.0), "core_radius": (24.0,),
               "axial_fabric": (1.0,)}   # the last: a model option, not a dimension

SOURCES = ("meshes/module3d.py", "fem_reference/solid3d.py",
           "studies/plane_strain_check.py", "fem_reference/material.py",
           "fem_reference/problem.py", "fem_reference/loadcell.py", "fem_reference/axisym.py",
           "fem_reference/compat.py", "fem_reference/results.py")


def code_hash() -> str:
    """sha256 over the source files that produce the study (path + content, in order)."""
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for rel in SOURCES:
        h.update(rel.encode())
        h.update((root / rel).read_bytes())
    return h.hexdigest()


def _gas_for_radius_2d(r, a=25.0, b=27.0):
    """n = (p + p_atm) A / (p_atm A0) of the plane-strain ring with outer radius r (ODE)."""
    from fem_reference.axisym import inflate_to_radius
    from fem_reference.material import P_ATM
    with np.errstate(invalid="ignore"):   # trial BVP iterates may reach J <= 0 (log)
        p, ra = inflate_to_radius(a, b, float(r))
    return (p + P_ATM) * ra ** 2 / (P_ATM * a ** 2), p


def loadcell_2d_hardware(levels, radii, *, h=H_2D, progress=None) -> dict:
    """The 2D model (``problem.Model``) at gas amounts that give the hardware radius r(s),
    then the load cell. Continuation in gas from level to level (the pressure rises
    monotonically with gas, so gas control has no limit point)."""
    from mpi4py import MPI
    from dolfinx import fem
    from spring_model.errors import ConvergenceError
    from spring_model.layout import single
    from fem_reference import compat
    from fem_reference.material import DEPTH, P_ATM
    from fem_reference.results import outer_polygons
    from fem_reference.run import build_model
    from fem_reference.solid3d import slope_through_origin_fit
    t0 = time.perf_counter()
    model = build_model(single(), h=h, plates=True)
    comm = MPI.COMM_WORLD
    uvec = compat.petsc_vec(model.u)
    deltas = np.linspace(0, MAX_COMPRESSION, N_STEPS + 1)[1:]
    out = {"levels": list(map(float, levels)), "radius": [], "pressure": [], "n": [],
           "pressure_ode": [], "k": [], "force": [], "dofs": int(model.dofs)}
    n_cur = 1.0
    model.reset()

    def save():
        return uvec.copy(), model.p.copy()

    def restore(st):
        st[0].copy(uvec)
        model.u.x.scatter_forward()
        model.set_pressures(st[1])

    free = None
    for s, r in zip(levels, radii):
        n_t, p_ode = _gas_for_radius_2d(r)
        if free is not None:
            restore(free)
        model.x_right.value, model.x_left.value = 1e6, -1e6
        t, dt = 0.0, 0.25
        n0 = n_cur
        while t < 1 - 1e-12:
            dt = min(dt, 1 - t)
            st = save()
            try:
                model.solve_fixed([(n0 + (t + dt) * (n_t - n0)) * P_ATM * model.A0[0]])
                t += dt
                dt = min(1.5 * dt, 0.5)
            except ConvergenceError as e:
                restore(st)
                dt /= 2
                if dt < 1 / 256:
                    raise ConvergenceError(f"2D inflation to r = {r:.3g} mm: Newton failed "
                                           f"at gas fraction t = {t:.3g}: {e}") from None
            st[0].destroy()
        n_cur = n_t
        if free is not None:
            free[0].destroy()
        free = save()
        polys = outer_polygons(model)
        cur = polys[0][1]
        xr, xl = float(cur[:, 0].max()), float(cur[:, 0].min())
        rad = float(np.mean(np.linalg.norm(cur - cur.mean(axis=0), axis=1)))
        G = np.array([n_t * P_ATM * model.A0[0]])
        F, done = [], 0.0
        for d in deltas:
            step = d - done
            while done < d - 1e-12:
                trial = min(d, done + step)
                st = save()
                model.x_right.value, model.x_left.value = xr - trial / 2, xl + trial / 2
                try:
                    model.solve_fixed(G)
                    done = trial
                except ConvergenceError:
                    restore(st)
                    step /= 2
                    if step < 1e-3:
                        raise ConvergenceError(f"2D load cell at r = {r:.3g} mm: Newton "
                                               f"failed at compression {trial:.3g} mm") from None
                st[0].destroy()
            F.append(DEPTH * comm.allreduce(fem.assemble_scalar(model.plate_force_form)))
        out["radius"].append(rad)
        out["pressure"].append(float(free[1][0]))
        out["pressure_ode"].append(float(p_ode))
        out["n"].append(float(n_t))
        out["force"].append(F)
        out["k"].append(slope_through_origin_fit(deltas, F))
        if progress:
            progress(f"2D level {s:g}: r = {rad:.3f} mm, p = {free[1][0] * 1e3:.3f} kPa, "
                     f"k = {out['k'][-1]:.4f} N/mm")
    out["seconds"] = time.perf_counter() - t0
    return out


def run_study(*, quick=False, progress=None) -> dict:
    """The whole study; returns the JSON record (see module docstring)."""
    from meshes.module3d import TubeMesh
    from fem_reference.loadcell import membrane_strip
    from fem_reference.hardware import hardware_radius
    from fem_reference.solid3d import Geometry3D, loadcell_3d, strip_3d
    t0 = time.perf_counter()
    h0 = code_hash()          # of the sources as they were when the study started
    levels = list(SENS_LEVELS if quick else LEVELS)
    radii = hardware_radius(levels).tolist()
    meshes = MESHES[:1] if quick else MESHES
    base = Geometry3D()
    rec = {"levels": levels, "radius_target": radii,
           "travel": {"max_compression_mm": MAX_COMPRESSION, "steps": N_STEPS,
                      "note": "total compression; each plate moves half of it"}}
    two = loadcell_2d_hardware(levels, radii, progress=progress)
    rec["k_2d"], rec["radius_2d"] = two["k"], two["radius"]
    rec["pressure_2d"], rec["n_2d"], rec["force_2d"] = two["pressure"], two["n"], two["force"]
    rec["pressure_2d_ode"] = two["pressure_ode"]
    rec["dofs_2d"], rec["seconds_2d"] = two["dofs"], two["seconds"]

    ps = loadcell_3d(levels, radii, Geometry3D(plane_strain=True), TubeMesh(2, 32, 1),
                     max_compression=MAX_COMPRESSION, n_steps=N_STEPS, progress=progress)
    rec["guard_plane_strain_3d"] = {
        "k": ps["k"], "pressure": ps["pressure"], "radius": ps["radius"],
        "k_rel_diff_vs_2d": (np.array(ps["k"]) / np.array(two["k"]) - 1).tolist(),
        "pressure_rel_diff_vs_ode": (np.array(ps["pressure"]) / np.array(two["pressure_ode"])
                                     - 1).tolist(),
        "dofs": ps["dofs"], "seconds": ps["seconds"], "mesh": [2, 32, 1]}

    runs = []
    for mres in meshes:
        r3 = loadcell_3d(levels, radii, base, TubeMesh(*mres), max_compression=MAX_COMPRESSION,
                         n_steps=N_STEPS, progress=progress)
        r3["mesh"] = list(mres)
        runs.append(r3)
    fine = runs[-1]
    rec["k_3d"], rec["radius_3d"] = fine["k"], fine["radius"]
    rec["radius_3d_theta90"] = fine["radius_90"]
    rec["pressure_3d"], rec["n_3d"], rec["force_3d"] = fine["pressure"], fine["n"], fine["force"]
    rec["core_contact_3d"] = fine["core_contact"]
    rec["k_3d_by_mesh"] = {f"{m[0]}x{m[1]}x{m[2]}": r["k"] for m, r in zip(meshes, runs)}
    rec["pressure_3d_by_mesh"] = {f"{m[0]}x{m[1]}x{m[2]}": r["pressure"]
                                  for m, r in zip(meshes, runs)}
    rec["mesh_sizes"] = [{"n_r": m[0], "n_theta": m[1], "n_z": m[2], "dofs": r["dofs"],
                          "seconds": r["seconds"], "newton_iterations": r["newton_iterations"],
                          "tets_through_wall": m[0],
                          "h_theta_at_r_out_mm": 27.0 * np.pi / 2 / m[1],
                          "h_z_mm": base.half_height / m[2]} for m, r in zip(meshes, runs)]
    rec["k_3d_over_k_2d"] = (np.array(rec["k_3d"]) / np.array(rec["k_2d"])).tolist()

    # Sensitivity to the assumed dimensions (coarse mesh, SENS_LEVELS).
    coarse = TubeMesh(*MESHES[0])
    sl = list(SENS_LEVELS)
    sr = hardware_radius(sl).tolist()
    ref = (runs[0] if quick else
           loadcell_3d(sl, sr, base, coarse, max_compression=MAX_COMPRESSION, n_steps=N_STEPS,
                       progress=progress))
    sens = {"levels": sl, "mesh": list(MESHES[0]), "baseline": {"k": ref["k"],
                                                                "pressure": ref["pressure"]}}
    for name, values in SENSITIVITY.items():
        for val in values:
            g = Geometry3D(**{**asdict(base), name: val})
            r = loadcell_3d(sl, sr, g, coarse, max_compression=MAX_COMPRESSION,
                            n_steps=N_STEPS, progress=progress)
            sens[f"{name}={val:g}"] = {
                "k": r["k"], "pressure": r["pressure"], "core_contact": r["core_contact"],
                "k_rel_change": (np.array(r["k"]) / np.array(ref["k"]) - 1).tolist(),
                "pressure_rel_change": (np.array(r["pressure"]) / np.array(ref["pressure"])
                                        - 1).tolist()}
    rec["sensitivity"] = sens

    # Membrane strips.
    el, fs, L0 = membrane_strip(None)
    km2 = float(np.polyfit(el, fs, 1)[0])
    rec["k_membrane_2d"] = {"length": L0, "width": 84.0, "thickness": 2.0,
                            "kind": "plane strain (2D, per 84 mm depth)", "k_m": km2}
    strips = []
    for L, w in STRIPS_3D:
        st = strip_3d(L, w)
        strips.append(st)
        if progress:
            progress(f"3D strip {L:g} x {w:g} x 2 mm: k_m = {st['k_m']:.4f} N/mm")
    rec["k_membrane_3d"] = [{k: s[k] for k in ("length", "width", "thickness", "k_m",
                                                "k_m_initial", "dofs")} for s in strips]
    cmp_ = []
    for name, km in [("2D plane strain 27x84", km2)] + [
            (f"3D {s['length']:g}x{s['width']:g}", s["k_m"]) for s in strips]:
        cmp_.append({"strip": name, "k_m": km,
                     "k_m_lt_k_3d": [bool(km < k) for k in rec["k_3d"]],
                     "k_m_lt_k_2d": [bool(km < k) for k in rec["k_2d"]]})
    rec["k_m_lt_k_i"] = cmp_
    rec["assumptions"] = {
        **{k: v for k, v in asdict(base).items() if k not in ("plane_strain", "axial_fabric")},
        "axial_fabric": "0: fabric along the hoop only, as in 2D (axial_fabric = 1 in the "
                        "sensitivity: an axial fabric family of modulus k_f)",
        "sources": {"r_out": "r_min, paper Sec. III (54 mm diameter)",
                    "wall": "2 mm, as the 2D reference [ours]",
                    "rim_spacing": "assumed: free membrane length = module height 84 mm",
                    "rim_radius": "assumed: the rim carries the undeformed membrane (r_in)",
                    "core_radius": "assumed: 5 mm clear of the membrane"},
        "material": "fem_reference.material.Material() defaults (mu 0.03 MPa, nu 0.45, k_f 0.1"
                    " MPa, beta 0.35), fabric along the hoop only",
        "gas": "fixed amount, isothermal; the core's interior counts as gas volume",
        "plates": "rigid, frictionless, penalty 10 N/mm^3, normal e_x, closing symmetrically",
        "core": "rigid frictionless cylinder, penalty 10 N/mm^3",
        "levels": "mid-height outer radius r(s) = 27 + 23 s mm (hardware)",
        "level_0": "not run: at r = 27 mm the plates rest on the clamped rims (rigid)"}
    rec["code_hash"] = h0
    if code_hash() != h0:
        raise ValueError("the sources changed while the study ran: its code_hash would lie")
    rec["seconds"] = time.perf_counter() - t0
    rec["units"] = {"k": "N/mm", "force": "N", "length": "mm", "pressure": "MPa"}
    return rec
