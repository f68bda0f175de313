"""3D model of one module's membrane: the plane-strain assumption of the 2D reference checked.

Units: mm, N, MPa (= N/mm^2). One eighth of the module is modelled (symmetry planes x = 0,
y = 0 and mid-height z = 0; mesh: ``meshes.module3d``); every force is reported for the
whole module (x 4: the plate at +x touches the half x > 0, which is 4 eighths).

Model
- Membrane: tube of reference outer radius r_out = r_min = 27 mm, wall 2 mm, P2 displacement
  on affine tetrahedra, the 2D reference's material in 3D (``energy_3d``: tr C, not tr C + 1),
  fabric along the hoop a0 = e_theta only, tension only (as in 2D).
- Rims: the membrane is bonded to the rigid core's rims at z = +-rim_spacing / 2: the end face
  z = rim_spacing / 2 is clamped (u = 0, or a uniform radial shift rim_radius - r_in when the
  rim radius differs from the membrane's inner radius r_in = 25 mm).
- Core: a rigid frictionless cylinder of radius core_radius inside the membrane, by penalty
  on the inner surface, E_c = kappa_c / 2 int <R_c - r>_+^2 da (kappa_c = 10 N/mm^3).
- Gas: a fixed amount, isothermal: (p + p_atm) V = G. V is the volume enclosed by the
  membrane's inner surface, the rigid rim caps and the symmetry planes, from the divergence
  theorem with the in-plane field w = (x, y, 0) / 2 (div w = 1):
      V = int_cavity div w dv = oint w . n da = -1/2 int_inner (x, y) . (J F^-T N) dA
  (N the membrane's outward reference normal, which points into the cavity). The caps
  (z = const planes, n = +-e_z) and the mid-height plane have w . n = 0; the planes x = 0 and
  y = 0 stay planes through the axis (symmetry), where w . n = -x / 2 = 0 or -y / 2 = 0. So
  only the membrane's inner surface contributes, exactly for the discrete surface. The core's
  interior is counted as gas volume (open to the cavity, as the 2D model's cavity is the
  whole disc); the core's solid volume would be a constant dead volume [assumption].
  The pressure load is the exact conjugate of V: R_u = dPsi/du[v] - p dV/du[v].
- Plates (load cell): rigid, frictionless, normal e_x, penalty kappa = 10 N/mm^3 on the outer
  surface, as ``fem_reference.loadcell`` in 2D; the plates close symmetrically.
- Plane-strain mode (the guard): u_z = 0 everywhere and no rims: every z-slice is the 2D
  ring, half height = DEPTH / 2, so the forces equal the 2D model's (per-depth x DEPTH).

Newton: unknowns (u, p), bordered system by block elimination (one LU of K = dR_u/du with p
fixed, two solves). Either the gas amount G is fixed (load cell), or the mid-height outer
radius at theta = 0 is prescribed and p is its Lagrange multiplier (inflation to a level's
radius: no pressure limit point). Dirichlet dofs: rows and columns of K zeroed, 1 on the
diagonal; increments are 0 there (prescribed values are set before the Newton loop).
Serial only (the dof look-ups are local). Unconverged solves raise ConvergenceError naming
the load step.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, asdict

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

from meshes.module3d import TubeMesh, map_to_tube, parameter_box
from spring_model.errors import ConvergenceError, InputError

from . import compat
from .material import DEPTH, P_ATM, Material

QDEG = 4
KAPPA_PLATE = 10.0   # plate penalty [N/mm^3] (as the 2D load cell)
KAPPA_CORE = 10.0    # core penalty [N/mm^3]
IN, OUT, TOP = 1, 2, 3   # facet markers: inner surface, outer surface, clamped end face


@dataclass(frozen=True)
class Geometry3D:
    """Module geometry [mm]. rim_spacing, rim_radius, core_radius: not in the paper [assumed].

    r_out: reference outer radius = r_min (paper Sec. III: 54 mm diameter); wall: 2 mm (as 2D);
    rim_spacing: free membrane length between the clamped rims (84 mm: the module height,
    i.e. bonds of negligible width at the very ends) [assumed];
    rim_radius: radius of the clamped ring at the membrane's inner surface (25 mm: the rim
    carries the undeformed membrane) [assumed]; core_radius: rigid core between the rims
    (20 mm: room for pump, valve and battery, 5 mm clear of the membrane) [assumed].
    plane_strain: the guard mode (u_z = 0 everywhere, no rims, half height DEPTH / 2).
    axial_fabric: a second fabric family along e_z with modulus axial_fabric * k_f (same
    tension-only law); 0 by default, as the 2D model's fabric is hoop-only (a model option,
    kept here so the study's sensitivity loop can vary it like the dimensions).
    """
    r_out: float = 27.0
    wall: float = 2.0
    rim_spacing: float = 84.0
    rim_radius: float = 25.0
    core_radius: float = 20.0
    plane_strain: bool = False
    axial_fabric: float = 0.0   # axial fabric modulus / k_f (0: hoop only, as 2D) [assumed]

    @property
    def r_in(self) -> float:
        return self.r_out - self.wall

    @property
    def half_height(self) -> float:
        return 0.5 * DEPTH if self.plane_strain else 0.5 * self.rim_spacing

    def check(self):
        if not (0 < self.wall < self.r_out):
            raise InputError(f"wall = {self.wall} mm: expected 0 < wall < r_out = {self.r_out}")
        if not self.rim_spacing > 0:
            raise InputError(f"rim_spacing = {self.rim_spacing} mm: expected > 0")
        if not (0 < self.core_radius < self.r_in):
            raise InputError(f"core_radius = {self.core_radius} mm: expected 0 < it < "
                             f"r_in = {self.r_in}")
        if not self.axial_fabric >= 0:
            raise InputError(f"axial_fabric = {self.axial_fabric}: expected >= 0")
        if not (self.core_radius < self.rim_radius < self.r_out + 5):
            raise InputError(f"rim_radius = {self.rim_radius} mm: expected core_radius < it "
                             f"< r_out + 5")
        return self


def energy_3d(F, a0, mu, lam, k_f, beta):
    """Strain energy per reference volume [MPa], 3D form of ``material.energy_ufl``:
    W = mu/2 (tr C - 3 - 2 ln J) + lam/2 (ln J)^2 + k_f <e^2/2 + beta e^3/3>, e = |F a0| - 1 > 0.
    """
    import ufl
    C = F.T * F
    J = ufl.det(F)
    W = mu / 2 * (ufl.tr(C) - 3 - 2 * ufl.ln(J)) + lam / 2 * ufl.ln(J) ** 2
    e = ufl.sqrt(ufl.dot(a0, C * a0)) - 1
    return W + ufl.conditional(ufl.gt(e, 0), k_f * (e ** 2 / 2 + beta * e ** 3 / 3), 0)


@dataclass
class Options3D:
    max_iterations: int = 25
    du_tol: float = 1e-8      # [mm]
    dp_tol: float = 1e-11     # [MPa]
    dt0: float = 0.25
    dt_max: float = 0.5
    dt_min: float = 1.0 / 64


class Solid3D:
    """The meshed eighth module with compiled forms. Mutable (dolfinx Functions)."""

    def __init__(self, geom: Geometry3D | None = None, res: TubeMesh | None = None, *,
                 material: Material | None = None, options: Options3D | None = None,
                 comm=MPI.COMM_WORLD):
        geom = Geometry3D() if geom is None else geom
        res = TubeMesh() if res is None else res
        material = Material() if material is None else material
        options = Options3D() if options is None else options
        import ufl
        from dolfinx import fem, mesh as dmesh
        from dolfinx.fem import petsc as fpetsc
        if comm.size != 1:
            raise InputError(f"Solid3D runs serially (comm.size = {comm.size})")
        t0 = time.perf_counter()
        self.geom, self.res = geom.check(), res.check()
        self.material, self.options, self.comm = material, options, comm
        if geom.plane_strain and res.n_z != 1:
            res = TubeMesh(res.n_r, res.n_theta, 1)   # z-independent: one layer is exact
            self.res = res
        lo, hi = parameter_box(geom.r_out, geom.wall, geom.half_height)
        msh = dmesh.create_box(comm, [lo, hi], [res.n_r, res.n_theta, res.n_z],
                               dmesh.CellType.tetrahedron)
        msh.geometry.x[:] = map_to_tube(msh.geometry.x)
        compat.prepare_topology(msh)
        self.msh = msh
        a, b, Hh = geom.r_in, geom.r_out, geom.half_height
        tol = 1e-6 * b

        def rad(x):
            return np.sqrt(x[0] ** 2 + x[1] ** 2)
        fdim = 2
        f_in = dmesh.locate_entities_boundary(msh, fdim, lambda x: np.abs(rad(x) - a) < tol)
        f_out = dmesh.locate_entities_boundary(msh, fdim, lambda x: np.abs(rad(x) - b) < tol)
        f_top = dmesh.locate_entities_boundary(msh, fdim, lambda x: np.abs(x[2] - Hh) < tol)
        f_x0 = dmesh.locate_entities_boundary(msh, fdim, lambda x: np.abs(x[0]) < tol)
        f_y0 = dmesh.locate_entities_boundary(msh, fdim, lambda x: np.abs(x[1]) < tol)
        f_z0 = dmesh.locate_entities_boundary(msh, fdim, lambda x: np.abs(x[2]) < tol)
        idx = np.concatenate([f_in, f_out, f_top]).astype(np.int32)
        val = np.concatenate([np.full(len(f_in), IN), np.full(len(f_out), OUT),
                              np.full(len(f_top), TOP)]).astype(np.int32)
        o = np.argsort(idx)
        self.facets = dmesh.meshtags(msh, fdim, idx[o], val[o])

        V = compat.vector_space(msh, 2)
        self.V = V
        self.u = fem.Function(V, name="displacement")
        self.dofs = V.dofmap.index_map.size_global * V.dofmap.index_map_bs
        bs = V.dofmap.index_map_bs
        Xn = V.tabulate_dof_coordinates()                 # (nodes, 3) reference node coords
        self.Xn = Xn

        # Dirichlet dofs (unrolled indices) and prescribed values (before ramping).
        def comp_dofs(facets, c):
            d = fem.locate_dofs_topological(V, fdim, facets.astype(np.int32))
            return bs * np.asarray(d, dtype=np.int64) + c
        fixed = [comp_dofs(f_x0, 0), comp_dofs(f_y0, 1), comp_dofs(f_z0, 2)]
        presc_idx, presc_val = [], []
        if geom.plane_strain:
            fixed.append(bs * np.arange(len(Xn), dtype=np.int64) + 2)
        else:
            d = np.asarray(fem.locate_dofs_topological(V, fdim, f_top.astype(np.int32)))
            shift = geom.rim_radius - a                       # uniform radial shift [mm]
            R = np.sqrt(Xn[d, 0] ** 2 + Xn[d, 1] ** 2)
            for c in range(3):
                fixed.append(bs * d.astype(np.int64) + c)
                presc_idx.append(bs * d.astype(np.int64) + c)
                presc_val.append(shift * Xn[d, c] / R if c < 2 else np.zeros(len(d)))
        self.fixed = np.unique(np.concatenate(fixed)).astype(PETSc.IntType)
        self.presc_idx = (np.concatenate(presc_idx) if presc_idx else np.zeros(0, np.int64))
        self.presc_val = (np.concatenate(presc_val) if presc_val else np.zeros(0))
        # control dof: u_x at the outer mid-height node on theta = 0, (b, 0, 0)
        node = int(np.argmin(np.linalg.norm(Xn - np.array([b, 0.0, 0.0]), axis=1)))
        if np.linalg.norm(Xn[node] - [b, 0, 0]) > tol:
            raise InputError("mesh has no node at (r_out, 0, 0)")
        self.ic = bs * node
        node90 = int(np.argmin(np.linalg.norm(Xn - np.array([0.0, b, 0.0]), axis=1)))
        self.ic90 = bs * node90 + 1
        self.out_nodes = np.asarray(fem.locate_dofs_topological(V, fdim, f_out.astype(np.int32)))

        # Forms.
        m = material
        v, du = ufl.TestFunction(V), ufl.TrialFunction(V)
        X = ufl.SpatialCoordinate(msh)
        x = X + self.u
        Fv = ufl.Identity(3) + ufl.grad(self.u)
        rX = ufl.sqrt(X[0] ** 2 + X[1] ** 2)
        a0 = ufl.as_vector([-X[1] / rX, X[0] / rX, 0.0])
        W = energy_3d(Fv, a0, m.mu, m.lam, m.k_f, m.beta)
        self.kf_axial = fem.Constant(msh, compat.ScalarType(geom.axial_fabric * m.k_f))
        ez = ufl.as_vector([0.0, 0.0, 1.0])
        e_ax = ufl.sqrt(ufl.dot(ez, Fv.T * Fv * ez)) - 1                # axial fabric strain
        W = W + ufl.conditional(ufl.gt(e_ax, 0), self.kf_axial * (e_ax ** 2 / 2
                                                                  + m.beta * e_ax ** 3 / 3), 0)
        md = {"quadrature_degree": QDEG}
        dx = ufl.Measure("dx", domain=msh, metadata=md)
        ds = ufl.Measure("ds", domain=msh, subdomain_data=self.facets, metadata=md)
        self.x_plate = fem.Constant(msh, compat.ScalarType(1e6))     # plate position [mm]
        self.p_c = fem.Constant(msh, compat.ScalarType(0.0))         # gauge pressure [MPa]
        g_pl = ufl.max_value(x[0] - self.x_plate, 0)                 # plate penetration [mm]
        r_x = ufl.sqrt(x[0] ** 2 + x[1] ** 2)
        self.R_core = fem.Constant(msh, compat.ScalarType(geom.core_radius))   # [mm]
        g_co = ufl.max_value(self.R_core - r_x, 0)                   # core penetration [mm]
        Psi = (W * dx + KAPPA_PLATE / 2 * g_pl ** 2 * ds(OUT)
               + KAPPA_CORE / 2 * g_co ** 2 * ds(IN))
        N = ufl.FacetNormal(msh)
        nJ = ufl.det(Fv) * ufl.inv(Fv).T * N
        Vol = -0.5 * (x[0] * nJ[0] + x[1] * nJ[1]) * ds(IN)          # eighth cavity [mm^3]
        dV = ufl.derivative(Vol, self.u, v)
        R = ufl.derivative(Psi, self.u, v) - self.p_c * dV
        self.R_form = compat.form(R)
        self.J_form = compat.form(ufl.derivative(R, self.u, du))
        self.a_form = compat.form(dV)
        self.V_form = compat.form(Vol)
        self.force_form = compat.form(4 * KAPPA_PLATE * g_pl * ds(OUT))   # whole module [N]
        self.core_pen_form = compat.form(g_co * ds(IN))
        self.W_form = compat.form(W * dx)

        self._fpetsc = fpetsc
        self.A = fpetsc.create_matrix(self.J_form)
        self.Rvec = fpetsc.create_vector(self.R_form)
        self.avec = fpetsc.create_vector(self.a_form)
        self.ksp = PETSc.KSP().create(comm)
        self.ksp.setType("preonly")
        self.ksp.getPC().setType("lu")
        self.ksp.getPC().setFactorSolverType("mumps")
        self.p = 0.0
        self.V0 = self.volume()
        self.setup_seconds = time.perf_counter() - t0
        self.newton_iterations = 0

    # -- basic quantities -----------------------------------------------------------------
    def volume(self) -> float:
        """Deformed cavity volume of the eighth [mm^3]."""
        from dolfinx import fem
        return float(fem.assemble_scalar(self.V_form))

    def mid_radius(self):
        """Deformed mid-height outer radius at theta = 0 and 90 deg [mm]."""
        U = self.u.x.array
        return (self.geom.r_out + float(U[self.ic]), self.geom.r_out + float(U[self.ic90]))

    def outer_x_max(self) -> float:
        """Largest deformed x of the outer surface's nodes [mm] (first plate contact)."""
        U = self.u.x.array.reshape(-1, 3)
        return float(np.max(self.Xn[self.out_nodes, 0] + U[self.out_nodes, 0]))

    def plate_force(self) -> float:
        """Force of the module on one plate [N] (whole module)."""
        from dolfinx import fem
        return float(fem.assemble_scalar(self.force_form))

    def core_penetration(self) -> float:
        """int <R_c - r>_+ da over the eighth's inner surface [mm^3] (0: no core contact)."""
        from dolfinx import fem
        return float(fem.assemble_scalar(self.core_pen_form))

    def set_pressure(self, p: float):
        self.p = float(p)
        self.p_c.value = self.p

    def reset(self):
        self.u.x.array[:] = 0.0
        self.set_pressure(0.0)
        self.x_plate.value = 1e6

    # -- Newton ---------------------------------------------------------------------------
    def _assemble(self):
        fp = self._fpetsc
        for vec, frm in ((self.Rvec, self.R_form), (self.avec, self.a_form)):
            with vec.localForm() as loc:
                loc.set(0.0)
            fp.assemble_vector(vec, frm)
            vec.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
            vec.setValues(self.fixed, np.zeros(len(self.fixed)))
            vec.assemble()
        self.A.zeroEntries()
        fp.assemble_matrix(self.A, self.J_form)
        self.A.assemble()
        self.A.zeroRowsColumns(self.fixed, 1.0)

    def newton(self, *, G=None, radius=None, what="solve"):
        """Newton on (u, p) at a fixed gas amount G [N mm] (eighth) or a prescribed mid-height
        outer radius [mm]; returns iterations, raises ConvergenceError."""
        if (G is None) == (radius is None):
            raise InputError("newton: give exactly one of G, radius")
        opt = self.options
        uvec = compat.petsc_vec(self.u)
        x0, y = uvec.duplicate(), uvec.duplicate()
        try:
            for it in range(1, opt.max_iterations + 1):
                self._assemble()
                self.ksp.setOperators(self.A)
                self.Rvec.scale(-1.0)
                if not np.isfinite(self.Rvec.norm()):
                    raise ConvergenceError(f"{what}: non-finite residual (inverted elements?)")
                try:
                    self.ksp.solve(self.Rvec, x0)
                    self.ksp.solve(self.avec, y)
                except PETSc.Error as e:
                    raise ConvergenceError(f"{what}: linear solve failed (PETSc {e.ierr})") from None
                # K du - a dp = -R_u  =>  du = x0 + dp y
                if G is not None:   # (p + p_atm) V - G = 0, linearised
                    c = self.p + P_ATM
                    Rg = c * self.volume() - G
                    dp = (-Rg - c * self.avec.dot(x0)) / (self.volume() + c * self.avec.dot(y))
                else:               # u_x(control) = radius - r_out
                    xa, ya = x0.getArray(readonly=True), y.getArray(readonly=True)
                    gap = radius - self.geom.r_out - self.u.x.array[self.ic]
                    dp = (gap - xa[self.ic]) / ya[self.ic]
                x0.axpy(dp, y)
                dn = x0.norm(PETSc.NormType.NORM_INFINITY)
                if not (np.isfinite(dn) and np.isfinite(dp)):
                    raise ConvergenceError(f"{what}: non-finite Newton increment")
                if dn > 0.5 * self.geom.r_out:
                    raise ConvergenceError(f"{what}: Newton increment {dn:.3g} mm too large")
                uvec.axpy(1.0, x0)
                self.u.x.scatter_forward()
                self.set_pressure(self.p + dp)
                self.newton_iterations += 1
                if dn <= opt.du_tol and abs(dp) <= opt.dp_tol:
                    return it
            raise ConvergenceError(f"{what}: no convergence in {opt.max_iterations} Newton "
                                   "iterations")
        finally:
            x0.destroy()
            y.destroy()

    def _save(self):
        return self.u.x.array.copy(), self.p

    def _restore(self, st):
        self.u.x.array[:] = st[0]
        self.u.x.scatter_forward()
        self.set_pressure(st[1])

    def inflate_to_radius(self, r_target: float, progress=None, *, from_current=False) -> dict:
        """Load-step the mid-height outer radius (and the rim shift) to r_target [mm], from the
        reference state or (``from_current``) from the current free (plate-less) state.
        Returns {radius, radius_90, pressure, G, n, volume, steps, seconds}.
        """
        t0 = time.perf_counter()
        opt = self.options
        if from_current:
            self.x_plate.value = 1e6
            r0 = self.mid_radius()[0]
            ramp0 = 1.0               # rim shift already applied
        else:
            self.reset()
            r0 = self.geom.r_out
            ramp0 = 0.0
        t, dt, steps = 0.0, opt.dt0, 0
        prev = None
        while t < 1 - 1e-12:
            dt = min(dt, 1 - t)
            st = self._save()
            if prev is not None:          # secant predictor
                w = dt / (t - prev[0])
                self.u.x.array[:] = st[0] + w * (st[0] - prev[1][0])
                self.set_pressure(st[1] + w * (st[1] - prev[1][1]))
            self.u.x.array[self.presc_idx] = (ramp0 + (1 - ramp0) * (t + dt)) * self.presc_val
            try:
                its = self.newton(radius=r0 + (t + dt) * (r_target - r0),
                                  what=f"inflation to r = {r_target:.3g} mm, load step "
                                       f"{steps + 1} (t = {t:.4g} -> {t + dt:.4g})")
            except ConvergenceError as e:
                self._restore(st)
                dt /= 2
                if dt < opt.dt_min:
                    raise ConvergenceError(f"{e} (step cut below {opt.dt_min})") from None
                continue
            prev = (t, st)
            t += dt
            steps += 1
            if its <= 6:
                dt = min(1.5 * dt, opt.dt_max)
        Vc = self.volume()
        G = (self.p + P_ATM) * Vc
        r, r90 = self.mid_radius()
        if progress:
            progress(f"  inflated to r = {r:.3f} mm: p = {self.p * 1e3:.3f} kPa, "
                     f"n = {G / (P_ATM * self.V0):.4f}, {steps} steps")
        return {"radius": r, "radius_90": r90, "pressure": self.p, "G": G,
                "n": G / (P_ATM * self.V0), "volume": Vc, "steps": steps,
                "seconds": time.perf_counter() - t0}

    def compress(self, compressions, progress=None) -> dict:
        """Plates close symmetrically at the current (inflated) state's fixed gas amount:
        total compression delta [mm] (plate travel delta / 2 per side). Returns
        {compression, force [N], pressure [MPa], core_penetration, x0}."""
        G = (self.p + P_ATM) * self.volume()
        x0 = self.outer_x_max()
        forces, press, pen = [], [], []
        done = 0.0
        for d in compressions:
            step = d - done
            while done < d - 1e-12:
                trial = min(d, done + step)
                st = self._save()
                self.x_plate.value = x0 - trial / 2
                try:
                    self.newton(G=G, what=f"load cell at r0 = {x0:.3g} mm, compression "
                                          f"{trial:.3g} mm")
                    done = trial
                except ConvergenceError as e:
                    self._restore(st)
                    step /= 2
                    if step < 1e-3:
                        raise ConvergenceError(f"{e} (step cut below 1e-3 mm)") from None
            forces.append(self.plate_force())
            press.append(self.p)
            pen.append(self.core_penetration())
            if progress:
                progress(f"  compression {d:.2f} mm: F = {forces[-1]:.4f} N, "
                         f"p = {self.p * 1e3:.3f} kPa")
        return {"compression": list(map(float, compressions)), "force": forces,
                "pressure": press, "core_penetration": pen, "x0": x0}


def slope_through_origin_fit(d, F) -> float:
    """k [N/mm]: least-squares slope of F against delta over (0, 0) and the samples (as 2D)."""
    d0 = np.concatenate([[0.0], d])
    F0 = np.concatenate([[0.0], F])
    return float(np.polyfit(d0, F0, 1)[0])


def loadcell_3d(levels, radii, geom=None, res=None, *, max_compression=4.0,
                n_steps=4, material=None, progress=None) -> dict:
    """Free inflation to ``radii`` [mm] (one per level) and the load cell at each.

    Returns {levels, radius, pressure, n, k [N/mm], force [N] per level, compression [mm],
    dofs, seconds, core_contact (per level: max core penetration integral)}.
    """
    t0 = time.perf_counter()
    geom = Geometry3D() if geom is None else geom
    model = Solid3D(geom, res, material=material)
    deltas = np.linspace(0, max_compression, n_steps + 1)[1:]
    out = {"levels": [float(s) for s in levels], "radius": [], "radius_90": [],
           "pressure": [], "n": [], "k": [], "force": [], "pressure_loaded": [],
           "core_contact": [], "compression": deltas.tolist(), "dofs": int(model.dofs)}
    state = None     # free inflated state of the previous level (continuation)
    if np.any(np.diff(np.asarray(radii, dtype=float)) <= 0):
        raise InputError(f"radii {list(radii)}: expected increasing (continuation)")
    for s, r in zip(levels, radii):
        if progress:
            progress(f"3D {'plane strain' if geom.plane_strain else 'clamped'} "
                     f"{asdict(geom)} {model.res}: level {s:g} (r = {r:.3f} mm)")
        if state is not None:
            model._restore(state)
        inf = model.inflate_to_radius(float(r), progress, from_current=state is not None)
        state = model._save()
        cmp_ = model.compress(deltas, progress)
        out["radius"].append(inf["radius"])
        out["radius_90"].append(inf["radius_90"])
        out["pressure"].append(inf["pressure"])
        out["n"].append(inf["n"])
        out["force"].append(cmp_["force"])
        out["pressure_loaded"].append(cmp_["pressure"])
        out["core_contact"].append(float(max(cmp_["core_penetration"])))
        out["k"].append(slope_through_origin_fit(deltas, cmp_["force"]))
    out["seconds"] = time.perf_counter() - t0
    out["newton_iterations"] = model.newton_iterations
    return out


def strip_3d(length, width, *, thickness=2.0, stretch=1.85, steps=8, material=None,
             h=3.0) -> dict:
    """Pull a free-edged membrane strip (length x width x thickness [mm], fabric along the
    length) clamped in rigid grips at both ends to ``stretch``; quarter-symmetric in width and
    thickness, half in length. Returns {elongation [mm], force [N], k_m [N/mm] (least-squares
    slope over the range, as 2D), k_m_initial, dofs}."""
    material = Material() if material is None else material
    import ufl
    from dolfinx import fem, mesh as dmesh
    from dolfinx.fem import petsc as fpetsc
    comm = MPI.COMM_SELF
    Lh, Wh, th = 0.5 * length, 0.5 * width, 0.5 * thickness
    n = [max(4, math.ceil(Lh / h)), max(2, math.ceil(Wh / h)), 1]   # 2 P2 layers in the wall
    msh = dmesh.create_box(comm, [np.zeros(3), np.array([Lh, Wh, th])], n,
                           dmesh.CellType.tetrahedron)
    compat.prepare_topology(msh)
    V = compat.vector_space(msh, 2)
    u = fem.Function(V)
    m = material
    Fv = ufl.Identity(3) + ufl.grad(u)
    W = energy_3d(Fv, ufl.as_vector([1.0, 0.0, 0.0]), m.mu, m.lam, m.k_f, m.beta)
    dx = ufl.Measure("dx", domain=msh, metadata={"quadrature_degree": QDEG})
    R = ufl.derivative(W * dx, u, ufl.TestFunction(V))
    Rf, Jf = compat.form(R), compat.form(ufl.derivative(R, u, ufl.TrialFunction(V)))
    tol = 1e-9
    loc = lambda f: dmesh.locate_entities_boundary(msh, 2, f)  # noqa: E731
    dofs = lambda fac, c: 3 * np.asarray(fem.locate_dofs_topological(V, 2, fac), np.int64) + c  # noqa: E731,E501
    grip = loc(lambda x: np.abs(x[0] - Lh) < tol)
    gx = dofs(grip, 0)
    fixed = np.unique(np.concatenate([dofs(loc(lambda x: np.abs(x[0]) < tol), 0),
                                      dofs(loc(lambda x: np.abs(x[1]) < tol), 1),
                                      dofs(loc(lambda x: np.abs(x[2]) < tol), 2),
                                      gx, dofs(grip, 1), dofs(grip, 2)])).astype(PETSc.IntType)
    A, b = fpetsc.create_matrix(Jf), fpetsc.create_vector(Rf)
    ksp = PETSc.KSP().create(comm)
    ksp.setType("preonly")
    ksp.getPC().setType("lu")
    ksp.getPC().setFactorSolverType("mumps")
    du = b.duplicate()
    el = np.linspace(0, (stretch - 1) * length, steps + 1)
    forces = [0.0]
    Xs = V.tabulate_dof_coordinates()
    for k, e in enumerate(el[1:], start=1):
        # affine predictor: the increment of a uniform stretch (the grips move with it)
        u.x.array[0::3] += (el[k] - el[k - 1]) / 2 * Xs[:, 0] / Lh
        u.x.array[gx] = e / 2
        for it in range(30):
            with b.localForm() as lb:
                lb.set(0.0)
            fpetsc.assemble_vector(b, Rf)
            b.setValues(fixed, np.zeros(len(fixed)))
            b.assemble()
            b.scale(-1.0)
            A.zeroEntries()
            fpetsc.assemble_matrix(A, Jf)
            A.assemble()
            A.zeroRowsColumns(fixed, 1.0)
            ksp.setOperators(A)
            ksp.solve(b, du)
            compat.petsc_vec(u).axpy(1.0, du)
            u.x.scatter_forward()
            dn = du.norm(PETSc.NormType.NORM_INFINITY)
            if not np.isfinite(dn):
                break
            if dn < 1e-9:
                break
        else:
            dn = np.inf
        if not dn < 1e-9:
            raise ConvergenceError(f"strip {length}x{width} mm: Newton failed at load step {k} "
                                   f"(elongation {e:.3g} mm)")
        with b.localForm() as lb:
            lb.set(0.0)
        fpetsc.assemble_vector(b, Rf)
        f_grip = float(np.sum(b.getArray(readonly=True)[gx]))   # reaction on the grip [N]
        forces.append(4 * f_grip)
    fs = np.array(forces)
    dofs_n = V.dofmap.index_map.size_global * 3
    for w in (A, b, du):
        w.destroy()
    return {"length": float(length), "width": float(width), "thickness": float(thickness),
            "elongation": el.tolist(), "force": fs.tolist(),
            "k_m": float(np.polyfit(el, fs, 1)[0]), "k_m_initial": float(fs[1] / el[1]),
            "dofs": int(dofs_n)}
