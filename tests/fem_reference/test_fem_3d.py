"""Plane strain checked in 3D (fem_reference.solid3d): guards on coarse meshes.

- the cavity volume formula is exact for the undeformed discrete surface;
- with u_z = 0 everywhere and no rims the 3D model is the 2D ring: its free inflation matches
  the plane-strain axisymmetric ring ODE (``axisym``: the exact solution of that problem,
  axisymmetric because the free ring is) and its load-cell k(s) the 2D model's within 2 %;
- a free-edged 3D strip has the small-strain uniaxial stiffness (E + k_f) w t / L;
- the clamped model inflates to the target radius, needs less pressure than plane strain
  (the bulge's meridional tension carries part of it), more with an axial fabric, and a
  failed solve raises.
"""
import numpy as np
import pytest

from fem_reference.axisym import inflate_to_radius
from fem_reference.hardware import hardware_radius
from fem_reference.loadcell import loadcell_fem
from fem_reference.material import P_ATM, Material
from fem_reference.solid3d import (Geometry3D, Options3D, Solid3D, loadcell_3d,
                                   slope_through_origin_fit, strip_3d)
from meshes.module3d import TubeMesh, chord_volume
from spring_model.errors import ConvergenceError, InputError

PS = Geometry3D(plane_strain=True)
PS_MESH = TubeMesh(2, 32, 1)


@pytest.fixture(scope="module")
def plane_strain_model():
    return Solid3D(PS, PS_MESH)


def test_cavity_volume_is_exact_for_the_discrete_surface(plane_strain_model):
    m = plane_strain_model
    exact = chord_volume(25.0, 32, 42.0)
    assert abs(m.V0 / exact - 1) < 1e-12, (m.V0, exact)
    # and 0.1 % of the round cylinder's eighth (chord error, 32 chords over 90 deg)
    assert abs(m.V0 / (np.pi / 4 * 25.0 ** 2 * 42.0) - 1) < 2e-3


def test_plane_strain_free_inflation_matches_ring_ode(plane_strain_model):
    m = plane_strain_model
    for r in (31.5395, 46.7143):
        res = m.inflate_to_radius(r)
        p_ode, r_in = inflate_to_radius(25.0, 27.0, r)
        print(f"r = {r}: p 3D {res['pressure']:.6e}, ODE {p_ode:.6e} MPa")
        assert abs(res["pressure"] / p_ode - 1) < 2e-3, (res["pressure"], p_ode)
        assert abs(res["radius_90"] - r) < 5e-3 * (r - 27), res["radius_90"]  # round
        assert abs((res["pressure"] + P_ATM) * m.volume() - res["G"]) < 1e-9 * res["G"]


def test_plane_strain_k_matches_2d_within_2_percent():
    levels = [0.25, 0.75]
    two = loadcell_fem(levels, h=1.0, max_compression=4.0, n_steps=4)
    radii = hardware_radius(levels).tolist()        # the 2D gas gives the hardware radius
    three = loadcell_3d(levels, radii, PS, PS_MESH, max_compression=4.0, n_steps=4)
    k2, k3 = np.array(two["k_module"]), np.array(three["k"])
    print(f"k 2D {k2}, 3D plane strain {k3} N/mm")
    assert np.all(np.abs(k3 / k2 - 1) < 0.02), (k2, k3)


def test_free_strip_has_the_uniaxial_small_strain_stiffness():
    m = Material()
    L, w, t = 40.0, 8.0, 2.0
    E = 2 * m.mu * (1 + m.nu)                  # Young's modulus [MPa]
    k_closed = (E + m.k_f) * w * t / L         # fabric adds k_f along the strip [N/mm]
    s = strip_3d(L, w, thickness=t, stretch=1.2, steps=2, h=2.0)
    print(f"k_m small strain {s['k_m_initial']:.5f}, closed form {k_closed:.5f} N/mm")
    assert abs(s["k_m_initial"] / k_closed - 1) < 0.03
    assert np.all(np.diff(s["force"]) > 0)


def test_clamped_inflation_reaches_the_radius_with_less_pressure_than_plane_strain():
    g = Geometry3D()
    m = Solid3D(g, TubeMesh(2, 6, 4))
    r = 36.0
    res = m.inflate_to_radius(r)
    assert abs(res["radius"] - r) < 1e-9
    assert abs(res["radius_90"] - r) < 0.02 * (r - 27), res["radius_90"]
    p_ps, _ = inflate_to_radius(25.0, 27.0, r)
    print(f"p clamped {res['pressure']:.4e}, plane strain {p_ps:.4e} MPa")
    assert 0 < res["pressure"] < p_ps
    F = m.compress([1.0, 2.0])["force"]
    assert 0 < F[0] < F[1]
    assert slope_through_origin_fit([1.0, 2.0], F) > 0


def test_unconverged_solve_raises_naming_the_load_step():
    m = Solid3D(Geometry3D(), TubeMesh(2, 6, 4), options=Options3D(max_iterations=1,
                                                                   dt_min=0.2))
    with pytest.raises(ConvergenceError, match="load step"):
        m.inflate_to_radius(40.0)


def test_axial_fabric_option_stiffens_the_meridian_and_is_checked():
    with pytest.raises(InputError, match="axial_fabric"):
        Geometry3D(axial_fabric=-1.0).check()
    r = 36.0
    p0 = Solid3D(Geometry3D(), TubeMesh(2, 6, 4)).inflate_to_radius(r)["pressure"]
    p1 = Solid3D(Geometry3D(axial_fabric=1.0), TubeMesh(2, 6, 4)).inflate_to_radius(r)["pressure"]
    print(f"p at r = {r} mm: hoop-only fabric {p0:.4e}, + axial fabric {p1:.4e} MPa")
    # the axial fabric carries meridional tension of the bulge: more pressure at one radius
    assert p1 > p0 * 1.005
