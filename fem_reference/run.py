"""Run one FEM configuration: ``run_configuration`` returns the result record (a plain dict,
the content of fem.json) and the solved Model; ``deformed_strain_field`` gives the raw arrays
of the deformed mesh for a render. Writing files (fem.json, XDMF, PNG) is the application's
job (``foamsim.fem_output``).
"""
from __future__ import annotations

import time

import numpy as np
from mpi4py import MPI

from meshes.geometry import spec_for_layout
from spring_model.errors import InputError
from spring_model.layout import Layout, check_levels, parse_layout

from .convergence import error_estimate
from .hardware import R_MIN, SleeveFabric
from .material import Material
from .problem import Model, Options
from .results import (OVERLAP_TOL, geometry_and_overlap, penalty_contact_forces,
                      sensor_values)

DEFAULT_H = 1.0   # default mesh size [mm] (h_contact = 0.35 h)


H_RANGE = (0.05, 2.0)   # admitted mesh sizes [mm]


def _check_h(h):
    if not (isinstance(h, (int, float)) and np.isfinite(h) and H_RANGE[0] <= h <= H_RANGE[1]):
        raise InputError(f"mesh size h = {h!r}: expected a mesh size in "
                         f"[{H_RANGE[0]}, {H_RANGE[1]}] mm")
    return float(h)


def _check_connected(spec):
    """Only module 0 is supported against rigid motion: every module must be bonded to it
    through contact patches (or the sleeve)."""
    M = spec.n_modules
    nb = np.asarray(spec.neighbour)
    on = np.asarray(spec.on_sleeve)
    parent = list(range(M + 1))            # node M: the sleeve

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a
    for i in range(M):
        for j in range(6):
            k = nb[i, j] if nb[i, j] >= 0 else (M if on[i, j] else -1)
            if k >= 0:
                parent[find(i)] = find(int(k))
    loose = [i for i in range(M) if find(i) != find(0)]
    if loose:
        raise InputError(f"layout {spec.name}: module {loose[0]} is not bonded to module 0 "
                         f"({len(loose)} loose); the FEM needs a connected collective")


def build_model(layout: Layout | str, *, sleeve=False, h=DEFAULT_H, fabric=None,
                comm=MPI.COMM_WORLD, material=None, plates=False, options=None,
                contact=None, sleeve_rest_level=None, mesh_file=None, **mesh_kw) -> Model:
    """The Model of ``layout`` (not yet solved). material / fabric / options: None = the
    defaults (``Material()``, ``hardware.SleeveFabric()``, ``Options()``), made fresh per
    call. ``mesh_file``: see ``Model``. No spring-model parameter enters (docs/fem.md)."""
    material = Material() if material is None else material
    options = Options() if options is None else options
    if isinstance(layout, str):
        layout = parse_layout(layout)
    spec = spec_for_layout(layout, sleeve=sleeve, r_out=R_MIN, h=_check_h(h), **mesh_kw)
    _check_connected(spec)
    from .problem import sleeve_rest_stretch
    fabric = SleeveFabric() if fabric is None else fabric
    lam_g = sleeve_rest_stretch(spec, fabric, sleeve_rest_level) if spec.has_sleeve() else 1.0
    return Model(spec, material=material, fabric=fabric, comm=comm, plates=plates,
                 options=options, contact=contact, sleeve_stretch=lam_g, mesh_file=mesh_file)


def record(model: Model, levels, *, steps, iterations, seconds) -> dict:
    """The result record of a solved model (every rank gets the same dict)."""
    sv = sensor_values(model)
    pc = penalty_contact_forces(model)
    cs, rs, ov, sp = geometry_and_overlap(model, with_sensors=True)
    mods = []
    for i in range(model.M):
        mods.append({
            "id": i, "level": float(levels[i]), "center": [float(cs[i, 0]), float(cs[i, 1])],
            "radius": float(rs[i]), "pressure": float(model.p[i]),
            "module_contact_force": float(pc[i, 0]), "sleeve_contact_force": float(pc[i, 1]),
            "sensors": [{"index": j,
                         "position": [float(sp[i, j, 0]), float(sp[i, j, 1])],
                         "membrane_strain": float(sv["membrane_strain"][i, j]),
                         "surface_strain": float(sv["surface_strain"][i, j]),
                         "hoop_force": float(sv["hoop_force"][i, j]),
                         "contact_force": float(sv["contact_force"][i, j]),
                         "squeeze_force": float(sv["squeeze_force"][i, j])} for j in range(6)],
        })
    return {
        "converged": True, "dofs": int(model.dofs), "seconds": float(seconds),
        "load_steps": int(steps), "newton_iterations": int(iterations),
        "max_overlap": float(ov), "overlap_valid": bool(ov <= OVERLAP_TOL),
        "contact": model.contact is not None,
        "sleeve_rest_stretch": float(model.sleeve_stretch),
        "overlap_tolerance": OVERLAP_TOL,
        "units": {"length": "mm", "force": "N", "pressure": "MPa", "depth_mm": 84.0},
        "layout": model.spec.name, "sleeve": model.spec.has_sleeve(),
        "mesh": {k: v for k, v in model.spec.key().items()
                 if k not in ("centres", "neighbour", "on_sleeve", "name")},
        "ranks": model.comm.size,
        "mesh_error_estimate": error_estimate(model.spec.h),
        "modules": mods,
    }


def run_configuration(layout, levels, *, sleeve=False, h=DEFAULT_H, fabric=None,
                      comm=MPI.COMM_WORLD, options=None, material=None,
                      contact=None, sleeve_rest_level=None, mesh_file=None, progress=None):
    """Mesh, inflate to ``levels`` and post-process. Returns (record, model).

    ``contact``: None (default) = penalty contact with a sleeve, and without a sleeve only
    when the contact-free solution shows overlap (then it is solved again with contact);
    True / False force it on / off. ``sleeve_rest_level``: level(s) at which the sleeve is at
    rest (at the hardware radius r(s) of those levels, times ``fabric.rest_factor``); default 0
    (deflated lattice). ``fabric``: the sleeve's material (``hardware.SleeveFabric``).
    ``mesh_file``: a .msh
    meshed from this configuration's spec, read instead of meshing (see ``Model``).
    progress : optional callback ``progress(stage, done, total, note)`` at the stages (mesh
        and model, inflation, post-processing; a contact re-solve). Per load step progress
        needs a callback in ``Model.solve`` (fem_reference/problem.py).
    Raises InputError for bad input (levels outside [0, 1], a failed mesh) and
    ConvergenceError when Newton fails after step cutting.
    """
    def note(text):
        if progress is not None and comm.rank == 0:
            progress("fem", None, None, text)
    t0 = time.perf_counter()
    if isinstance(layout, str):
        layout = parse_layout(layout)
    s = check_levels(levels, layout.n_modules)
    note(f"{layout.name}: mesh and model (h = {h} mm)")
    model = build_model(layout, sleeve=sleeve, h=h, fabric=fabric, comm=comm,
                        options=options, material=material, contact=contact,
                        sleeve_rest_level=sleeve_rest_level, mesh_file=mesh_file)
    note(f"{layout.name}: {model.dofs} dofs, inflating ({time.perf_counter() - t0:.1f} s)")
    steps, its = model.solve(s, progress=progress)
    note(f"{layout.name}: {steps} load steps, {its} Newton iterations; post-processing "
         f"({time.perf_counter() - t0:.1f} s)")
    rec = record(model, s, steps=steps, iterations=its, seconds=0.0)
    if contact is None and model.contact is None and not rec["overlap_valid"]:
        # membranes overlap without contact: solve again with penalty contact
        note(f"{layout.name}: membranes overlap; solving again with contact")
        model = build_model(layout, sleeve=sleeve, h=h, fabric=fabric, comm=comm,
                            options=options, material=material, contact=True,
                            sleeve_rest_level=sleeve_rest_level, mesh_file=mesh_file)
        steps, its = model.solve(s, progress=progress)
        rec = record(model, s, steps=steps, iterations=its, seconds=0.0)
    rec["seconds"] = comm.allreduce(time.perf_counter() - t0, op=MPI.MAX)
    return rec, model


def deformed_strain_field(model: Model, emax):
    """Raw arrays of the deformed mesh and a cell field, gathered on rank 0 (as dolfinx's
    ``plot.vtk_mesh`` gives raw arrays; wrapping them for rendering is the caller's job).

    emax : a DG0 function on ``model.msh`` (e.g. ``max_principal_strain`` of
        ``results.fields``). Returns (points (N, 2) deformed [mm], triangles (T, 3) int,
        values (T,)) on rank 0, None on the other ranks."""
    from . import compat
    from dolfinx import fem
    V1 = compat.vector_space(model.msh, 1)
    u1 = fem.Function(V1)
    u1.interpolate(model.u)
    X = V1.tabulate_dof_coordinates()[:, :2] + u1.x.array.reshape(-1, 2)
    cells = compat.dofmap_array(V1)
    n_own = model.msh.topology.index_map(2).size_local
    vals = emax.x.array[model.qdof[:n_own]]
    data = model.comm.gather((X, cells[:n_own], vals), root=0)
    if model.comm.rank != 0:
        return None
    pts, tris, vv, off = [], [], [], 0
    for X, c, v in data:
        pts.append(X)
        tris.append(c + off)
        vv.append(v)
        off += len(X)
    return np.vstack(pts), np.vstack(tris), np.concatenate(vv)
