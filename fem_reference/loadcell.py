"""Virtual load-cell experiments of paper Fig. 2e in the FEM reference.

Module: a single module, inflated to level s (closed valve: fixed gas), is pressed between
two rigid, frictionless plates (a wall and the load cell) by frictionless penalty contact
(kappa = 10 N/mm^3 on the outer boundary, penetration ~1e-3 mm at the forces here). The
plates start touching the inflated module and close symmetrically by a total compression
delta in ``n_steps`` steps up to ``max_compression``; the force on the load-cell plate is
F = DEPTH * int kappa <x - x_plate>_+ ds [N]. k(s) is the least-squares slope of F against
delta [N/mm]. Symmetric closing with the supports at 0/90/180 deg keeps the problem free of
rigid motions.

Membrane: a strip of the membrane of rest length l0 (``membrane_rest_length``), wall
thickness and the module depth, fabric along the strip, plane strain (the module's core
holds the membrane's height), pulled to 1.85x its length. k_m is the slope of force against
elongation (least squares over the whole range); ``k_m_initial`` the small-strain slope.
"""
from __future__ import annotations

import numpy as np
from mpi4py import MPI

from .material import DEPTH, P_ATM, Material


def _module_curve(model, s, deltas, comm):
    from dolfinx import fem
    from .gas import gas_amount
    from . import compat
    from .results import outer_polygons
    from spring_model.errors import ConvergenceError
    model.reset()
    model.x_right.value = 1e6
    model.x_left.value = -1e6
    model.solve([s], prefix=f"load cell level {s:g}")
    polys = outer_polygons(model)
    ext = None
    if comm.rank == 0:
        cur = polys[0][1]
        ext = (float(cur[:, 0].max()), float(cur[:, 0].min()))
    xr, xl = comm.bcast(ext, root=0)
    G = gas_amount([s], model.material, model.spec.wall, model.spec.r_out) * P_ATM * model.A0
    force_form = model.plate_force_form
    F = []
    done = 0.0
    for d in deltas:
        step = d - done
        while done < d - 1e-12:
            trial = min(d, done + step)
            uvec = compat.petsc_vec(model.u)
            save_u, save_p = uvec.copy(), model.p.copy()
            model.x_right.value = xr - trial / 2
            model.x_left.value = xl + trial / 2
            try:
                model.solve_fixed(G)
                done = trial
            except ConvergenceError:
                save_u.copy(uvec)
                model.u.x.scatter_forward()
                model.set_pressures(save_p)
                step /= 2
                if step < 1e-3:
                    raise ConvergenceError(f"load cell level {s:g}: Newton failed at "
                                           f"compression {trial:.3g} mm") from None
            save_u.destroy()
        F.append(DEPTH * comm.allreduce(fem.assemble_scalar(force_form), op=MPI.SUM))
    return np.array(F), 2 * xr


def membrane_strip(params=None, *, material=None, wall=2.0, n=8, stretch=1.85,
                   steps=8, comm=MPI.COMM_WORLD):
    """Pull a membrane strip to ``stretch``; returns (elongations [mm], forces [N], L0 [mm])."""
    import ufl
    from dolfinx import fem, mesh
    from spring_model.params import load_params
    from . import compat
    from .material import energy_ufl
    params = params if params is not None else load_params(None)
    L0 = params.module.membrane_rest_length
    msh = mesh.create_rectangle(comm, [np.array([0.0, 0.0]), np.array([L0, wall])],
                                [max(4, int(n * L0 / wall / 4)), n // 2],
                                mesh.CellType.triangle)
    compat.prepare_topology(msh)
    V = compat.vector_space(msh, 2)
    u = fem.Function(V)
    v = ufl.TestFunction(V)
    m = material if material is not None else Material()
    F = ufl.variable(ufl.Identity(2) + ufl.grad(u))
    W = energy_ufl(F, ufl.as_vector([1.0, 0.0]), m.mu, m.lam, m.k_f, m.beta)
    dx = ufl.Measure("dx", domain=msh, metadata={"quadrature_degree": 4})
    R = ufl.derivative(W * dx, u, v)
    Jf = ufl.derivative(R, u, ufl.TrialFunction(V))
    left = mesh.locate_entities_boundary(msh, 1, lambda x: np.isclose(x[0], 0.0))
    right = mesh.locate_entities_boundary(msh, 1, lambda x: np.isclose(x[0], L0))
    corner = mesh.locate_entities_boundary(msh, 0, lambda x: np.isclose(x[0], 0) & np.isclose(x[1], 0))
    Vx, Vy = V.sub(0), V.sub(1)
    pull = fem.Constant(msh, compat.ScalarType(0.0))
    bcs = [fem.dirichletbc(compat.ScalarType(0.0), fem.locate_dofs_topological(Vx, 1, left), Vx),
           fem.dirichletbc(pull, fem.locate_dofs_topological(Vx, 1, right), Vx),
           fem.dirichletbc(compat.ScalarType(0.0), fem.locate_dofs_topological(Vy, 0, corner), Vy)]
    problem = compat.nonlinear_problem(R, u, bcs, Jf)
    solver = compat.newton_solver(comm, problem)
    solver.rtol, solver.atol, solver.max_it = 1e-12, 1e-12, 30
    solver.convergence_criterion = "incremental"
    ksp = solver.krylov_solver
    ksp.setType("preonly")
    ksp.getPC().setType("lu")
    # reaction on the right edge: virtual work of the residual with a unit x field there
    ft = mesh.meshtags(msh, 1, np.sort(right).astype(np.int32), np.full(len(right), 1, np.int32))
    ds = ufl.Measure("ds", domain=msh, subdomain_data=ft)
    P = ufl.diff(W, F)
    force = compat.form(ufl.dot(P * ufl.as_vector([1.0, 0.0]), ufl.as_vector([1.0, 0.0])) * ds(1))
    el = np.linspace(0, (stretch - 1) * L0, steps + 1)
    forces = [0.0]
    for d in el[1:]:
        pull.value = d
        its, conv = compat.newton_solve(solver, u)
        if not conv:
            from spring_model.errors import ConvergenceError
            raise ConvergenceError(f"membrane strip: Newton failed at elongation {d:.3g} mm")
        u.x.scatter_forward()
        forces.append(DEPTH * comm.allreduce(fem.assemble_scalar(force), op=MPI.SUM))
    return el, np.array(forces), L0


def loadcell_fem(levels, params=None, *, h=1.0, max_compression=4.0, n_steps=4,
                 comm=MPI.COMM_WORLD, material=None, mesh_file=None) -> dict:
    """Virtual Fig. 2e in the FEM: k(s) of a module per level and k_m of a membrane strip.

    Returns {"levels", "k_module" [N/mm], "compression" [mm], "force" [N] (per level),
    "free_width" [mm] (per level), "k_membrane" [N/mm], "k_membrane_initial" [N/mm],
    "strip": {"elongation", "force", "rest_length"}}. ``mesh_file``: a .msh of the single
    module at mesh size h, read instead of meshing.
    """
    from spring_model.errors import InputError
    from spring_model.layout import single
    from spring_model.params import load_params
    from .run import build_model
    params = params if params is not None else load_params(None)
    s_all = np.asarray(levels, dtype=float).ravel()
    if not len(s_all) or np.any(~np.isfinite(s_all) | (s_all < 0) | (s_all > 1)):
        raise InputError(f"load cell levels {s_all.tolist()}: expected levels in [0, 1]")
    if not (0 < max_compression < params.module.r_min):
        raise InputError(f"max_compression = {max_compression}: expected 0 < it < r_min")
    model = build_model(single(), h=h, comm=comm, plates=True,
                        material=material, mesh_file=mesh_file)
    deltas = np.linspace(0, max_compression, n_steps + 1)[1:]
    ks, forces, widths = [], [], []
    for s in s_all:
        F, w = _module_curve(model, float(s), deltas, comm)
        d0 = np.concatenate([[0.0], deltas])
        F0 = np.concatenate([[0.0], F])
        ks.append(float(np.polyfit(d0, F0, 1)[0]))
        forces.append(F.tolist())
        widths.append(w)
    el, fs, L0 = membrane_strip(params, material=material, comm=comm)
    km = float(np.polyfit(el, fs, 1)[0])
    km0 = float(fs[1] / el[1])
    return {"levels": s_all.tolist(), "k_module": ks, "compression": deltas.tolist(),
            "force": forces, "free_width": widths, "k_membrane": km,
            "k_membrane_initial": km0,
            "strip": {"elongation": el.tolist(), "force": fs.tolist(), "rest_length": L0},
            "units": {"k": "N/mm", "force": "N", "length": "mm"}, "dofs": int(model.dofs)}
