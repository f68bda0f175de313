"""Every difference between dolfinx 0.5.2 (Debian 12) and 0.9 (Debian 13) used by foamsim.

Nothing else in ``fem_reference`` may branch on the dolfinx version.
"""
from __future__ import annotations

import numpy as np
import dolfinx
from dolfinx import fem, geometry, plot
from dolfinx import mesh as dmesh

VERSION = tuple(int(x) for x in dolfinx.__version__.split(".")[:2])
NEW = VERSION >= (0, 8)

if NEW:
    ScalarType = dolfinx.default_scalar_type
else:
    from petsc4py import PETSc
    ScalarType = PETSc.ScalarType


def prepare_topology(msh):
    """Build entity->cell connectivity for every entity dimension.

    0.5.2 computed it on demand; 0.9 raises ("Missing dims 0->2") in
    ``locate_dofs_topological`` and facet look-ups unless it exists. Harmless on 0.5.2.
    """
    tdim = msh.topology.dim
    for d in range(tdim):
        msh.topology.create_connectivity(d, tdim)
    return msh


def model_to_mesh(model, comm, rank: int = 0, gdim: int = 2):
    """(mesh, cell_tags, facet_tags) from a gmsh model, ghosted across shared facets.

    0.5.2 ghosts shared facets by default; 0.9 defaults to no ghosts, and then refuses the
    interior-facet (dS) integrals of the sensor arcs on facets between processes.
    """
    from dolfinx.io import gmshio
    if NEW:
        part = dmesh.create_cell_partitioner(dmesh.GhostMode.shared_facet)
        msh, ct, ft = gmshio.model_to_mesh(model, comm, rank, gdim=gdim, partitioner=part)
    else:
        msh, ct, ft = gmshio.model_to_mesh(model, comm, rank, gdim=gdim)
    return prepare_topology(msh), ct, ft


def vector_space(msh, degree: int, family: str = "Lagrange"):
    if NEW:
        return fem.functionspace(msh, (family, degree, (msh.geometry.dim,)))
    return fem.VectorFunctionSpace(msh, (family, degree))


def tensor_space(msh, degree: int, family: str = "DG"):
    d = msh.geometry.dim
    if NEW:
        return fem.functionspace(msh, (family, degree, (d, d)))
    return fem.TensorFunctionSpace(msh, (family, degree))


def scalar_space(msh, degree: int, family: str = "Lagrange"):
    if NEW:
        return fem.functionspace(msh, (family, degree))
    return fem.FunctionSpace(msh, (family, degree))


def petsc_vec(u):
    """The PETSc vector of a Function."""
    return u.x.petsc_vec if NEW else u.vector


def dofmap_array(V) -> np.ndarray:
    """(num_cells, dofs_per_cell) local dof indices (unblocked)."""
    lst = V.dofmap.list
    if NEW:
        return np.asarray(lst)
    n = lst.num_nodes
    return lst.array.reshape(n, -1)


def interpolation_points(V):
    ip = V.element.interpolation_points
    return ip() if callable(ip) else ip


def expression(expr, V):
    return fem.Expression(expr, interpolation_points(V))


def form(F, options=None):
    opts = options or {}
    if NEW:
        return fem.form(F, form_compiler_options=opts)
    return fem.form(F, form_compiler_params=opts)


def nonlinear_problem(F, u, bcs, J, options=None):
    from dolfinx.fem.petsc import NonlinearProblem
    opts = options or {}
    if NEW:
        return NonlinearProblem(F, u, bcs=bcs, J=J, form_compiler_options=opts)
    return NonlinearProblem(F, u, bcs=bcs, J=J, form_compiler_params=opts)


def bb_tree(msh):
    if NEW:
        return geometry.bb_tree(msh, msh.topology.dim)
    return geometry.BoundingBoxTree(msh, msh.topology.dim)


def colliding_cells(msh, tree, pts):
    """First colliding cell per point (-1 if none on this rank)."""
    pts = np.ascontiguousarray(pts, dtype=np.float64)
    cand = (geometry.compute_collisions_points(tree, pts) if NEW
            else geometry.compute_collisions(tree, pts))
    coll = geometry.compute_colliding_cells(msh, cand, pts)
    out = -np.ones(len(pts), dtype=np.int32)
    for k in range(len(pts)):
        c = coll.links(k)
        if len(c):
            out[k] = c[0]
    return out


def vtk_mesh(V_or_mesh):
    return plot.vtk_mesh(V_or_mesh) if NEW else plot.create_vtk_mesh(V_or_mesh)


def write_meshtags(xdmf, tags, msh):
    if NEW:
        xdmf.write_meshtags(tags, msh.geometry)
    else:
        xdmf.write_meshtags(tags)


def fix_xdmf_namespace(path, comm):
    """dolfinx 0.9 writes an https XInclude namespace that VTK's reader cannot parse."""
    if NEW and comm.rank == 0:
        from pathlib import Path
        p = Path(path)
        p.write_text(p.read_text().replace('xmlns:xi="https://www.w3.org/2001/XInclude"',
                                           'xmlns:xi="http://www.w3.org/2001/XInclude"'))
    comm.Barrier()


def set_bc(b, bcs, x0=None, scale=1.0):
    """b[bc dofs] = scale (g - x0); 0.9 renamed ``scale`` to ``alpha``."""
    from dolfinx.fem import petsc as fpetsc
    if NEW:
        fpetsc.set_bc(b, bcs, x0=x0, alpha=scale)
    else:
        fpetsc.set_bc(b, bcs, x0=x0, scale=scale)


def newton_solver(comm, problem):
    from dolfinx.nls.petsc import NewtonSolver
    return NewtonSolver(comm, problem)


def newton_solve(solver, u):
    """(iterations, converged) on both versions."""
    n, conv = solver.solve(u)
    return int(n), bool(conv)
