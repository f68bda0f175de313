"""The plane-strain FEM model of a Foambot collective, gas-filled cavities, and its Newton solver.

Units: mm, N, MPa (= N/mm^2). Everything is per unit depth inside the solver; forces
reported in N are multiplied by the module depth ``DEPTH`` (84 mm, plane strain: the rigid
core holds the membrane at top and bottom).

Unknowns: the P2 displacement u and one gauge pressure p_i per cavity. Equations:

    R_u = dPsi/du[v] + sum_i p_i int_{cavity i} J F^-T N . v dS = 0      (equilibrium)
    R_i = (p_i + p_atm) A_i(u) - G_i = 0                                 (isothermal gas)

with A_i the deformed cavity area (exact for the discrete boundary) and G_i = n(s_i) p_atm
A0_i from the frozen table in ``fem_reference.gas``. Newton solves the bordered system (u and
the M pressures) as one sparse matrix: one LU factorisation and one solve per iteration, or
only a solve on the last factorisation in the asymptotic phase (chord steps). Load steps
grow while they cost few factorisations; the intermediate ones are converged to a path
tolerance, the last one to ``Options.du_tol`` / ``dp_tol``.
Inflation is gas-controlled, so the pressure limit point of pressure control does not arise.
Rigid motions are removed by three statically determinate supports on module 0's cavity
(u_y = 0 at 0 and 180 deg, u_x = 0 at 90 deg), which carry no load at equilibrium because
every load is internal.
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

import ufl
from dolfinx import fem, mesh as dmesh
from dolfinx.fem import petsc as fpetsc

from meshes.geometry import MeshSpec, OUTER, CAVITY, ARC0, PATCH0
from spring_model.errors import ConvergenceError, InputError
from spring_model.layout import DIRECTIONS

from . import compat
from .gas import gas_amount
from .hardware import SleeveFabric, hardware_radius
from .material import P_ATM, Material, energy_ufl

_DEBUG = bool(os.environ.get("FOAMSIM_FEM_DEBUG"))   # report every Newton iteration
QDEG = 4                      # quadrature degree for every form
F_CAV, F_ARC, F_OUT = 1, 2, 3  # combined facet markers: cavity, sensor arcs, other outer


def load_mesh(spec: MeshSpec, comm=MPI.COMM_WORLD, mesh_file=None):
    """Build (or reuse) the cached .msh on rank 0 and distribute it: (mesh, cell_tags, facet_tags).

    ``mesh_file``: read this .msh instead (it must have been meshed from ``spec``, e.g. a
    file shipped with the tests so that two gmsh versions see the same mesh).
    """
    from meshes.builder import build_mesh, ensure_gmsh
    path, err = None, None
    if comm.rank == 0:
        try:
            if mesh_file is not None:
                path = str(mesh_file)
                if not Path(path).is_file():
                    raise InputError(f"mesh file {path!r}: no such file (expected a gmsh .msh)")
            else:
                path = str(build_mesh(spec))
        except InputError as e:
            err = str(e)
    path, err = comm.bcast((path, err), root=0)
    if err:
        raise InputError(err)
    import gmsh
    if comm.rank == 0:
        ensure_gmsh()
        gmsh.model.add("foamsim_read")
        gmsh.merge(path)
    try:
        msh, ct, ft = compat.model_to_mesh(gmsh.model, comm, 0, gdim=2)
    finally:
        if comm.rank == 0:
            gmsh.model.remove()
    return msh, ct, ft


@dataclass
class Options:
    """Solver options (defaults are the reference settings)."""
    dt0: float = 0.25          # first load increment (fraction of the target levels)
    dt_max: float = 0.5
    dt_min: float = 1.0 / 256
    max_iterations: int = 25
    du_tol: float = 1e-8       # [mm] converged when max|du| <= du_tol ...
    dp_tol: float = 1e-11      # [MPa] ... and max|dp| <= dp_tol (the final load step)
    # intermediate load steps only start the next one (the equilibrium at t = 1 does not
    # depend on the path): converged there at max|du| <= du_path, max|dp| <= dp_path
    du_path: float = 1e-4      # [mm]
    dp_path: float = 1e-7      # [MPa]
    linear_solver: str = "mumps"
    chord: bool = True         # reuse the last factorisation while it contracts (``_newton``)


CHORD_RATE = 0.25   # keep the factorisation while |du_k| <= CHORD_RATE |du_k-1|
CHORD_START = 1e-3  # [mm] ... and only once |du| <= CHORD_START (the asymptotic phase)
CHORD_CAP = 3       # at most CHORD_CAP * max_iterations iterations, chord steps included


class Model:
    """A meshed collective with its function spaces, fields and compiled forms.

    Mutable by nature (holds dolfinx Functions); the configuration (levels, plate
    positions) is passed to ``solve``.
    """

    def __init__(self, spec: MeshSpec, *, material: Material | None = None,
                 fabric: SleeveFabric | None = None,
                 comm=MPI.COMM_WORLD, plates: bool = False, options: Options | None = None,
                 contact: bool | None = None, sleeve_stretch: float = 1.0, mesh_file=None):
        t0 = time.perf_counter()
        material = Material() if material is None else material
        fabric = SleeveFabric() if fabric is None else fabric
        options = Options() if options is None else options
        self.fabric = fabric
        self.spec, self.material, self.comm, self.options = spec, material, comm, options
        self.M = spec.n_modules
        self.msh, self.ct, self.ft = load_mesh(spec, comm, mesh_file)
        msh = self.msh
        tdim = 2
        msh.topology.create_connectivity(tdim - 1, tdim)
        imap = msh.topology.index_map(tdim)
        n_cells = imap.size_local + imap.num_ghosts
        self.cell_tag = np.zeros(n_cells, dtype=np.int64)
        self.cell_tag[self.ct.indices] = self.ct.values
        mod = self.cell_tag // 1000 - 1
        kind = self.cell_tag % 1000
        self.cell_module, self.cell_kind = mod, kind
        is_membrane = (mod >= 0) & (kind < PATCH0)
        is_patch = (mod >= 0) & (kind >= PATCH0) & (kind < PATCH0 + 6)

        self.V = compat.vector_space(msh, 2)
        self.Q = compat.scalar_space(msh, 0, "DG")
        self.Q2 = compat.vector_space(msh, 0, "DG")
        self.u = fem.Function(self.V, name="displacement")
        self.dofs = self.V.dofmap.index_map.size_global * self.V.dofmap.index_map_bs
        self.qdof = compat.dofmap_array(self.Q)[:, 0]
        self.q_owned = self.Q.dofmap.index_map.size_local

        # Cell fields.
        m = material
        cen = spec.centres_mm()
        mu_s = fabric.mu if spec.has_sleeve() else m.mu
        mu = np.where(is_membrane, m.mu, np.where(is_patch, m.mu * m.patch_factor, mu_s))
        kf = np.where(is_membrane, m.k_f, 0.0)
        c_cell = np.where((mod >= 0)[:, None], cen[np.maximum(mod, 0)], 0.0)
        axis = np.zeros((n_cells, 2))
        axis[is_patch] = DIRECTIONS[(kind[is_patch] - PATCH0) % 6]
        self.mu_c = self._dg0(mu)
        # Sleeve rest length: growth stretch lam_g along the band (F_e = F F_g^-1), ramped
        # with the load parameter t so that sleeve and modules grow together.
        is_sleeve = mod < 0
        self.sleeve_stretch = float(sleeve_stretch)
        tb = np.zeros((n_cells, 2))
        if spec.has_sleeve() and is_sleeve.any():
            tb[is_sleeve] = _band_tangents(spec, dmesh.compute_midpoints(
                msh, 2, np.flatnonzero(is_sleeve).astype(np.int32))[:, :2])
        self.tband_c = self._dg0v(tb)
        self.lamg_c = self._dg0(np.where(is_sleeve, self.sleeve_stretch, 1.0))
        self.t_load = fem.Constant(msh, compat.ScalarType(0.0))
        self.kf_c = self._dg0(kf)
        self.chi_m = self._dg0(is_membrane.astype(float))
        self.cen_c = self._dg0v(c_cell)
        self.axis_c = self._dg0v(axis)
        self.p_c = fem.Function(self.Q, name="pressure")

        # Facet markers.
        fv = self.ft.values
        fk, fm = fv % 1000, fv // 1000 - 1
        comb = np.zeros_like(fv)
        comb[fk == CAVITY] = F_CAV
        comb[(fk >= ARC0) & (fk < ARC0 + 6)] = F_ARC
        comb[fk == OUTER] = F_OUT
        keep = comb > 0
        order = np.argsort(self.ft.indices[keep])
        self.facets = dmesh.meshtags(msh, 1, self.ft.indices[keep][order].astype(np.int32),
                                     comb[keep][order].astype(np.int32))
        md = {"quadrature_degree": QDEG}
        dx = ufl.Measure("dx", domain=msh, metadata=md)
        ds = ufl.Measure("ds", domain=msh, subdomain_data=self.facets, metadata=md)
        dS = ufl.Measure("dS", domain=msh, subdomain_data=self.facets, metadata=md)

        # Cavity dofs per module (blocked, owned) for the area-derivative vectors a_i.
        bs = self.V.dofmap.index_map_bs
        n_owned = self.V.dofmap.index_map.size_local * bs
        self.cav_dofs = []
        for i in range(self.M):
            fac = self.ft.indices[(fk == CAVITY) & (fm == i)].astype(np.int32)
            d = fem.locate_dofs_topological(self.V, 1, fac)
            dd = (bs * d[:, None] + np.arange(bs)[None, :]).ravel()
            self.cav_dofs.append(dd[dd < n_owned])
        self.n_owned = n_owned

        # Kinematics and forms.
        v, du = ufl.TestFunction(self.V), ufl.TrialFunction(self.V)
        q = ufl.TestFunction(self.Q)
        X = ufl.SpatialCoordinate(msh)
        d = X - self.cen_c
        a0 = ufl.as_vector([-d[1], d[0]]) / ufl.sqrt(ufl.dot(d, d) + 1e-30)
        self.a0 = a0
        Fv = ufl.variable(ufl.Identity(2) + ufl.grad(self.u))
        lam_c = self.mu_c * 2 * m.nu / (1 - 2 * m.nu)
        lam_t = 1 + self.t_load * (self.lamg_c - 1)
        tt = ufl.outer(self.tband_c, self.tband_c)
        Fe = Fv * (ufl.Identity(2) + (1 / lam_t - 1) * tt)     # = Fv off the sleeve
        W = lam_t * energy_ufl(Fe, a0, self.mu_c, lam_c, self.kf_c, m.beta)
        P = ufl.diff(W, Fv)
        self.F, self.P, self.W = Fv, P, W
        J = ufl.det(Fv)
        N = ufl.FacetNormal(msh)
        nJ = J * ufl.inv(Fv).T * N          # deformed normal * ds/dS
        x = X + self.u
        Pi = W * dx
        self.plates = plates
        if plates:
            self.kappa = fem.Constant(msh, compat.ScalarType(10.0))     # [N/mm^3]
            self.x_right = fem.Constant(msh, compat.ScalarType(1e6))
            self.x_left = fem.Constant(msh, compat.ScalarType(-1e6))
            gR = ufl.max_value(x[0] - self.x_right, 0)
            gL = ufl.max_value(self.x_left - x[0], 0)
            Pi += self.kappa / 2 * (gR ** 2 + gL ** 2) * ds((F_ARC, F_OUT))
            self.plate_force_form = compat.form(self.kappa * gR * ds((F_ARC, F_OUT)),
                                                {"quadrature_degree": QDEG})
            # x force of the plates on the outer surface, per cell next to it [N/mm depth]
            # (the arcs' cells are the sensor sectors, so grouping by cell tag gives per arc)
            self.plate_arc_form = compat.form(self.kappa * (gL - gR) * q * ds(F_ARC))
        R = ufl.derivative(Pi, self.u, v) + self.p_c * ufl.inner(nJ, v) * ds(F_CAV)
        self.R_form = compat.form(R)
        self.J_form = compat.form(ufl.derivative(R, self.u, du))
        self.b_form = compat.form(-ufl.inner(nJ, v) * ds(F_CAV))
        self.area_form = compat.form(-0.5 * ufl.dot(x, nJ) * q * ds(F_CAV))

        # Post-processing forms (per-cell contributions, grouped by cell tag).
        T = ufl.as_vector([-N[1], N[0]])
        Tp = ufl.as_vector([-N("+")[1], N("+")[0]])
        side = self.chi_m("+") * q("+") + self.chi_m("-") * q("-")
        self.arc_len_form = compat.form(q * ds(F_ARC) + side * dS(F_ARC))
        self.arc_def_form = compat.form(ufl.sqrt(ufl.dot(Fv * T, Fv * T)) * q * ds(F_ARC)
                                        + side * ufl.sqrt(ufl.dot(Fv("+") * Tp, Fv("+") * Tp))
                                        * dS(F_ARC))
        r_ref = ufl.sqrt(ufl.dot(d, d) + 1e-30)
        Fa = Fv * a0
        self.hoop_form = compat.form(ufl.dot(P * a0, Fa / ufl.sqrt(ufl.dot(Fa, Fa))) / r_ref
                                     * q * dx)
        Fd = Fv * self.axis_c
        self.patch_form = compat.form(ufl.dot(P * self.axis_c, Fd / ufl.sqrt(ufl.dot(Fd, Fd)
                                                                            + 1e-30)) * q * dx)
        self.vol_form = compat.form(q * dx)
        self.hoop_stretch_form = compat.form(ufl.sqrt(ufl.dot(Fa, Fa)) * q * dx)

        # Supports: module 0 cavity vertices at 0, 90, 180 deg.
        c0, a = cen[0], spec.r_in
        tol = 1e-6 * spec.r_out

        def at(th):
            p = c0 + a * np.array([math.cos(th), math.sin(th)])
            return lambda xx: (np.abs(xx[0] - p[0]) < tol) & (np.abs(xx[1] - p[1]) < tol)
        zero = compat.ScalarType(0)
        bcs = []
        for th, comp in ((0.0, 1), (math.pi, 1), (math.pi / 2, 0)):
            verts = dmesh.locate_entities(msh, 0, at(th))
            if comm.allreduce(len(verts), op=MPI.SUM) < 1:
                raise InputError(f"mesh {spec.name}: support vertex of module 0 at "
                                 f"{math.degrees(th):.0f} deg not found")
            Vc = self.V.sub(comp)
            dofs = fem.locate_dofs_topological(Vc, 0, verts)
            bcs.append(fem.dirichletbc(zero, dofs, Vc))
        self.bcs = bcs

        # Linear algebra.
        self.A = fpetsc.create_matrix(self.J_form)
        self.Rvec = fpetsc.create_vector(self.R_form)
        self.bvec = fpetsc.create_vector(self.b_form)
        self.areavec = fpetsc.create_vector(self.area_form)
        self.ksp = PETSc.KSP().create(comm)
        self.ksp.setType("preonly")
        pc = self.ksp.getPC()
        pc.setType("lu")
        if options.linear_solver:
            pc.setFactorSolverType(options.linear_solver)
        self.q_module = np.full(self.q_owned, -1, dtype=np.int64)
        self.q_tag = np.zeros(self.q_owned, dtype=np.int64)
        owned_cells = np.flatnonzero(self.qdof < self.q_owned)
        self.q_module[self.qdof[owned_cells]] = mod[owned_cells]
        self.q_tag[self.qdof[owned_cells]] = self.cell_tag[owned_cells]
        self.p = np.zeros(self.M)
        self._kb = None     # (bordered matrix, its CSR pattern): reused while the pattern holds
        self._kb_new = False
        self._xpat = None      # K's pattern united with the contact tangent's (``_with_extra``)
        self._xpat_k = None
        self.newton_log = []   # per Newton iteration: timings [s], |du|, |dp|, contact set
        self.step_log = []     # per load step attempt: t, dt, iterations, accepted
        self.A0 = self.areas()
        # penalty contact: on by default with a sleeve (modules otherwise pass through it)
        self.contact = None
        if contact if contact is not None else spec.has_sleeve():
            from .contact import Contact
            self.contact = Contact(self)
        self.setup_seconds = time.perf_counter() - t0

    # -- internals ---------------------------------------------------------------------------
    def _dg0(self, values):
        f = fem.Function(self.Q)
        f.x.array[self.qdof] = values
        f.x.scatter_forward()
        return f

    def _dg0v(self, values):
        f = fem.Function(self.Q2)
        qd = compat.dofmap_array(self.Q2)[:, 0]
        arr = f.x.array.reshape(-1, 2)
        arr[qd] = values
        f.x.scatter_forward()
        return f

    def _cell_sums(self, form_c):
        """Assemble a DG0 linear form: its owned entries (one per owned cell dof)."""
        vec = fpetsc.create_vector(form_c)
        with vec.localForm() as loc:
            loc.set(0.0)
        fpetsc.assemble_vector(vec, form_c)
        vec.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        arr = vec.getArray(readonly=True)
        vec.destroy()
        return arr

    def _sum_by(self, arr, keys, n):
        out = np.zeros(n)
        ok = keys >= 0
        np.add.at(out, keys[ok], arr[ok])
        tot = np.zeros(n)
        self.comm.Allreduce(out, tot, op=MPI.SUM)
        return tot

    def areas(self) -> np.ndarray:
        """Deformed cavity areas A_i [mm^2]."""
        arr = self._cell_sums(self.area_form)
        return self._sum_by(arr, self.q_module, self.M)

    def set_pressures(self, p):
        self.p = np.asarray(p, dtype=float).copy()
        mod = self.cell_module
        vals = np.where(mod >= 0, self.p[np.maximum(mod, 0)], 0.0)
        self.p_c.x.array[self.qdof] = vals
        self.p_c.x.scatter_forward()

    # -- Newton ----------------------------------------------------------------------------
    def _newton(self, G, progress=None, tol=None):
        """Newton on (u, p) at gas amounts G (M,); returns iterations, raises on failure.
        ``progress`` (with FOAMSIM_FEM_DEBUG set): called per iteration on rank 0.

        Each iteration solves the bordered system in one (``_bordered``)::

            [ K          -B     ] [du]   [ -R_u ]
            [ diag(c) B^T diag(A)] [dp] = [ -R_p ],   B = [a_1 ... a_M], c = p + p_atm

        (a_i = dA_i/du, nonzero on cavity i's dofs only): one sparse LU, one solve, instead of
        eliminating dp with M + 1 solves and M^2 dot products of full vectors.

        Chord steps (``Options.chord``): once |du| <= CHORD_START the next iterations reuse
        the last factorisation (residual, contact and one solve only) while each increment
        is at most CHORD_RATE times the previous; a chord step that does not contract (rate > 1) is discarded and
        the tangent factorised at that iterate. Converged when max|du| <= du_tol and
        max|dp| <= dp_tol after a fresh factorisation, or after a chord step of rate <= 1/2
        (its remaining error <= |du|). ``self.factorisations``: this call's count."""
        opt = self.options
        du_tol, dp_tol = (opt.du_tol, opt.dp_tol) if tol is None else tol
        uvec = compat.petsc_vec(self.u)
        du = uvec.duplicate()
        rhs = sol = None
        clock = time.perf_counter
        fresh, n_fact, d_prev = True, 0, None
        self.factorisations = 0
        try:
            for it in range(1, CHORD_CAP * opt.max_iterations + 1):
                tk = {"t0": clock()}
                # residual
                with self.Rvec.localForm() as loc:
                    loc.set(0.0)
                fpetsc.assemble_vector(self.Rvec, self.R_form)
                self.Rvec.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
                compat.set_bc(self.Rvec, self.bcs, x0=uvec, scale=-1.0)
                with self.bvec.localForm() as loc:
                    loc.set(0.0)
                fpetsc.assemble_vector(self.bvec, self.b_form)
                self.bvec.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
                compat.set_bc(self.bvec, self.bcs, scale=0.0)
                A = self.areas()
                c = self.p + P_ATM
                Rp = c * A - G
                barr = self.bvec.getArray(readonly=True)
                if fresh:
                    if n_fact >= opt.max_iterations:
                        break
                    self.A.zeroEntries()
                    fpetsc.assemble_matrix(self.A, self.J_form, bcs=self.bcs)
                    self.A.assemble()
                tk["assembly"] = clock()
                extra = None
                if self.contact is not None:
                    extra = self.contact.add_to(self.Rvec, tangent=fresh)
                tk["contact"] = clock()
                self.Rvec.scale(-1.0)
                rn = self.Rvec.norm()
                if not np.isfinite(rn):
                    raise ConvergenceError("non-finite residual (inverted elements?)")
                for o in (rhs, sol):
                    if o is not None:
                        o.destroy()
                Kb = self._bordered(c, A, barr, extra) if fresh else self._kb[0]
                rhs, sol = Kb.createVecRight(), Kb.createVecLeft()
                last = self.comm.rank == self.comm.size - 1
                rhs.setArray(np.concatenate([self.Rvec.getArray(readonly=True),
                                             -Rp if last else np.zeros(0)]))
                tk["bordered"] = clock()
                try:
                    if fresh:
                        self.ksp.setOperators(Kb)
                        self.ksp.setUp()
                        n_fact += 1
                    tk["factorisation"] = clock()
                    self.ksp.solve(rhs, sol)
                    tk["solve"] = clock()
                except PETSc.Error as e:
                    raise ConvergenceError(f"linear solve failed (PETSc error {e.ierr}: "
                                           "singular or non-finite tangent)") from None
                sarr = sol.getArray(readonly=True)
                n_loc = du.getLocalSize()
                du.setArray(sarr[:n_loc].copy())
                dp = self.comm.bcast(sarr[n_loc:].copy() if last else None,
                                     root=self.comm.size - 1)
                dnorm = du.norm(PETSc.NormType.NORM_INFINITY)
                ok = np.isfinite(dnorm) and np.all(np.isfinite(dp))
                rate = dnorm / d_prev if (ok and d_prev) else None
                if not fresh and not (ok and rate <= 1.0 and dnorm <= 0.5 * self.spec.r_out):
                    # the chord step does not contract: discard it, factorise here
                    self._log_iteration(tk, dnorm, dp, chord=True, applied=False)
                    fresh = True
                    continue
                if not ok:
                    raise ConvergenceError("non-finite Newton increment")
                if dnorm > 0.5 * self.spec.r_out:
                    raise ConvergenceError(f"Newton increment {dnorm:.3g} mm too large")
                if _DEBUG and progress is not None and self.comm.rank == 0:
                    progress("fem newton", it, opt.max_iterations,
                             f"|du| {dnorm:.3e} |dp| {np.max(np.abs(dp)):.3e}"
                             + ("" if fresh else " (chord)")
                             + (f" active {self.contact.active} pen "
                                f"{self.contact.max_penetration:.2e}"
                                if self.contact is not None else ""))
                uvec.axpy(1.0, du)
                self.u.x.scatter_forward()
                self.set_pressures(self.p + dp)
                self._log_iteration(tk, dnorm, dp, chord=not fresh, applied=True)
                self.factorisations = n_fact
                small = dnorm <= du_tol and np.max(np.abs(dp), initial=0) <= dp_tol
                # a chord step contracts linearly at rate r: the error left after it is
                # <= r / (1 - r) |du| <= |du| for r <= 1/2
                if small and (fresh or rate <= 0.5):
                    return it
                chord_ok = (opt.chord and dnorm <= CHORD_START
                            and (fresh or rate <= CHORD_RATE))
                fresh = not chord_ok
                d_prev = dnorm
            raise ConvergenceError(f"no convergence in {opt.max_iterations} Newton iterations")
        finally:
            for o in (du, rhs, sol):
                if o is not None:
                    o.destroy()

    def _log_iteration(self, tk, dnorm, dp, chord=False, applied=True):
        """Append this iteration's timings [s] and increments to ``self.newton_log``."""
        keys = ("assembly", "contact", "bordered", "factorisation", "solve")
        prev, row = tk["t0"], {"chord": chord, "applied": applied}
        for k in keys:
            row[k] = tk[k] - prev
            prev = tk[k]
        row["du"], row["dp"] = float(dnorm), float(np.max(np.abs(dp), initial=0))
        row["active"] = self.contact.active if self.contact is not None else 0
        row["new_pattern"] = self._kb_new and not chord
        self.newton_log.append(row)

    def _with_extra(self, ai, aj, av, extra):
        """K's owned rows (CSR ai, aj, av) plus the entries ``extra`` = (global rows, global
        cols, vals), duplicates summed, on a pattern that only grows: K's pattern united with
        every extra position seen so far (so that the matrix, and its factorisation's
        symbolic analysis, can be reused while no new position appears)."""
        n_loc = len(ai) - 1
        r0 = self.A.getOwnershipRange()[0]
        ncol = np.int64(self.A.getSize()[1])
        rows, cols, vals = extra
        keys = (np.asarray(rows, dtype=np.int64) - r0) * ncol + np.asarray(cols, dtype=np.int64)
        cache = self._xpat
        if cache is None or len(cache[0]) != len(aj) or not np.array_equal(cache[0], aj):
            kk = np.repeat(np.arange(n_loc, dtype=np.int64), np.diff(ai)) * ncol + aj
            cache = self._xpat = [aj.copy(), kk, np.zeros(0, dtype=np.int64), None, None, None]
            cache[3:] = self._merge_pattern(kk, cache[2], n_loc, ncol)
        kk, E = cache[1], cache[2]
        pos = np.searchsorted(cache[5], keys)
        new = (pos >= len(cache[5])) | (cache[5][np.minimum(pos, len(cache[5]) - 1)] != keys)
        if new.any():
            E = np.union1d(E, keys[new])    # not in the merged pattern, so not in K's
            cache[2] = E
            cache[3:] = self._merge_pattern(kk, E, n_loc, ncol)
            pos = np.searchsorted(cache[5], keys)
        si, sj = cache[3], cache[4]
        sv = np.zeros(len(sj))
        sv[self._xpat_k] = av
        np.add.at(sv, pos, vals)
        return si, sj, sv

    def _merge_pattern(self, kk, E, n_loc, ncol):
        """CSR (indptr, indices, keys) of K's keys kk united with the sorted extra keys E;
        sets ``self._xpat_k``, the positions of K's entries in it."""
        merged = np.insert(kk, np.searchsorted(kk, E), E)
        self._xpat_k = np.arange(len(kk)) + np.searchsorted(E, kk)
        r = merged // ncol
        si = np.zeros(n_loc + 1, dtype=np.int64)
        np.add.at(si, r + 1, 1)
        si = np.cumsum(si)
        return si, (merged - r * ncol).astype(PETSc.IntType), merged

    def _bordered(self, c, A, barr, extra=None):
        """The bordered Newton matrix (``_newton``) as one distributed AIJ matrix: K's rows
        (``self.A``, global rows 0..n-1 as dolfinx numbers them, plus the contact tangent's
        entries ``extra`` in this rank's rows) each with its cavity's border entry -a_i in
        column n + i, then the M pressure rows n + i = (c_i a_i, A_i) on the last rank.
        ``barr``: the owned entries of the area derivatives (bc dofs zeroed)."""
        comm, K, M = self.comm, self.A, self.M
        it = PETSc.IntType
        n_loc, n = K.getLocalSize()[0], K.getSize()[0]
        r0 = K.getOwnershipRange()[0]
        last = comm.rank == comm.size - 1
        ai, aj, av = K.getValuesCSR()
        if extra is not None:
            ai, aj, av = self._with_extra(ai, aj, av, extra)
        bcol = np.full(n_loc, -1, dtype=np.int64)
        for i, d in enumerate(self.cav_dofs):
            bcol[d] = n + i
        has = bcol >= 0
        nai = np.concatenate([[0], np.cumsum(np.diff(ai) + has)])
        naj = np.empty(nai[-1], dtype=it)
        nav = np.empty(nai[-1])
        lens = np.diff(ai)
        row = np.repeat(np.arange(n_loc), lens)
        pos = nai[row] + (np.arange(len(aj)) - ai[row])
        naj[pos], nav[pos] = aj, av
        br = np.flatnonzero(has)
        naj[nai[br + 1] - 1] = bcol[br]                  # after K's columns (< n): sorted
        nav[nai[br + 1] - 1] = -barr[br]
        # pressure rows: each cavity's (global dof, a_i) gathered on the last rank
        mine = [(r0 + d, barr[d]) for d in self.cav_dofs]
        parts = comm.gather(mine, root=comm.size - 1)
        if last:
            pj, pv, pl = [], [], []
            for i in range(M):
                cols = np.concatenate([p[i][0] for p in parts])
                vals = np.concatenate([p[i][1] for p in parts])
                o = np.argsort(cols)
                pj += [cols[o], [n + i]]
                pv += [c[i] * vals[o], [A[i]]]
                pl.append(len(cols) + 1)
            nai = np.concatenate([nai, nai[-1] + np.cumsum(pl)])
            naj = np.concatenate([naj, np.concatenate(pj).astype(it)])
            nav = np.concatenate([nav, np.concatenate(pv)])
        m_loc = n_loc + (M if last else 0)
        nai = nai.astype(it)
        old = self._kb
        same = old is not None and np.array_equal(old[1], nai) and np.array_equal(old[2], naj)
        if comm.allreduce(same, op=MPI.LAND):
            # the same pattern on every rank: new values in the same matrix, so that the
            # factorisation's symbolic analysis is reused (contact can add entries on one
            # rank: then a new matrix, on all, since both paths are collective)
            Kb = old[0]
            Kb.zeroEntries()
            Kb.setValuesCSR(nai, naj, nav)
            Kb.assemble()
            self._kb_new = False
            return Kb
        self._kb_new = True
        if old is not None:
            old[0].destroy()
        Kb = PETSc.Mat().createAIJ(size=((m_loc, n + M), (m_loc, n + M)),
                                   csr=(nai, naj, nav), comm=comm)
        Kb.assemble()
        self._kb = (Kb, nai, naj)
        return Kb

    def solve(self, levels, *, t_start=0.0, prefix="inflation", progress=None):
        """Inflate from the current state at load t_start (0: level 0) to ``levels``.

        The load parameter t in (0, 1] scales every level (s_i(t) = t s_i); failed steps
        are halved down to ``dt_min``. Returns (load_steps, newton_iterations). Raises
        ConvergenceError naming the load step and the levels reached. ``progress``: optional
        callback ``progress(stage, done, total, note)``, called on rank 0 after every accepted
        load step and every step cut.
        """
        say = progress if (progress is not None and self.comm.rank == 0) else None
        s = np.asarray(levels, dtype=float)
        opt = self.options
        n_of = lambda lv: gas_amount(lv, self.material, self.spec.wall, self.spec.r_out)  # noqa: E731
        G = lambda t: n_of(t * s) * P_ATM * self.A0  # noqa: E731
        uvec = compat.petsc_vec(self.u)
        t, dt = t_start, opt.dt0
        steps, its_total = 0, 0
        prev = None   # (t, u, p) of the previous converged state, for the predictor
        while t < 1.0 - 1e-12:
            dt = min(dt, 1.0 - t)
            u_save = uvec.copy()
            p_save = self.p.copy()
            if prev is not None:   # secant predictor
                w = dt / (t - prev[0])
                uvec.axpy(w, u_save - prev[1])
                self.u.x.scatter_forward()
                self.set_pressures(p_save + w * (p_save - prev[2]))
            n_log = len(self.newton_log)
            try:
                self.t_load.value = t + dt
                final = t + dt >= 1.0 - 1e-12
                its = self._newton(G(t + dt), say,
                                   None if final else (opt.du_path, opt.dp_path))
            except ConvergenceError as e:
                self.step_log.append({"t": t, "dt": dt, "iterations": len(self.newton_log)
                                      - n_log, "accepted": False, "reason": str(e)})
                u_save.copy(uvec)
                self.u.x.scatter_forward()
                self.set_pressures(p_save)
                self.t_load.value = t
                dt /= 2
                if dt < opt.dt_min:
                    raise ConvergenceError(
                        f"{prefix}: Newton failed at load step {steps + 1} (t = {t:.4g} -> "
                        f"{t + 2 * dt:.4g}) after step cutting; levels reached "
                        f"{_fmt(t * s)}: {e}") from None
                if say:
                    say("fem load step", steps, None, f"step cut at t = {t:.4g}: dt -> {dt:.4g}")
                continue
            if prev is not None:
                prev[1].destroy()
            prev = (t, u_save, p_save)
            self.step_log.append({"t": t, "dt": dt, "iterations": its, "accepted": True,
                                  "factorisations": self.factorisations})
            t += dt
            steps += 1
            its_total += its
            if say:
                say("fem load step", steps, None, f"t = {t:.4g}, {its} Newton iterations")
            nf = self.factorisations      # the cost of a step: its factorisations
            if nf <= 6:
                dt = min(dt * (2.0 if nf <= 4 else 1.5), opt.dt_max)
        if prev is not None:
            prev[1].destroy()
        return steps, its_total

    def solve_fixed(self, G):
        """One Newton solve at fixed gas amounts (plate moves in the load cell)."""
        return self._newton(np.asarray(G, dtype=float))

    def reset(self):
        self.t_load.value = 0.0
        compat.petsc_vec(self.u).set(0.0)
        self.u.x.scatter_forward()
        self.set_pressures(np.zeros(self.M))


def _fmt(a):
    a = np.asarray(a)
    if len(a) <= 8:
        return "[" + ", ".join(f"{x:.3g}" for x in a) + "]"
    return f"[min {a.min():.3g}, max {a.max():.3g}]"


def _band_tangents(spec: MeshSpec, x: np.ndarray) -> np.ndarray:
    """Unit tangents of the sleeve band at points x (N, 2): perpendicular to the direction
    from the nearest point of the hull of the module centres."""
    from meshes.builder import convex_hull
    hull = convex_hull(spec.centres_mm())
    n = len(hull)
    best = np.full(len(x), np.inf)
    q = np.zeros_like(x)
    for k in range(n if n > 2 else max(n - 1, 1)):
        a, b = hull[k], hull[(k + 1) % n]
        ab = b - a
        L2 = ab @ ab
        t = np.clip(((x - a) @ ab) / L2, 0, 1) if L2 > 0 else np.zeros(len(x))
        y = a + t[:, None] * ab
        d = np.linalg.norm(x - y, axis=1)
        sel = d < best
        best[sel], q[sel] = d[sel], y[sel]
    nrm = (x - q) / np.linalg.norm(x - q, axis=1)[:, None]
    return np.column_stack([-nrm[:, 1], nrm[:, 0]])


def sleeve_rest_stretch(spec: MeshSpec, fabric: SleeveFabric, rest_level=None) -> float:
    """Sleeve growth stretch lam_g: the band (meshed around the lattice of spacing 2 r_out +
    gap, i.e. modules of radius R_ref = r_out + gap / 2) is at rest around modules at the
    hardware radius r(s) of ``rest_level`` (the levels the sleeve rests at; default 0), its
    perimeter scaling with the lattice radius: lam_g = rest_factor r(s_rest) / R_ref, with the
    mean r over the modules. Hardware facts and the fabric's own inputs only."""
    R_ref = spec.r_out + spec.gap / 2
    s0 = 0.0 if rest_level is None else np.asarray(rest_level, dtype=float)
    r0 = float(np.mean(hardware_radius(s0, spec.r_out)))
    return fabric.rest_factor * r0 / R_ref
