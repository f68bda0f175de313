"""The same answers on dolfinx 0.5.2 (Debian 12) and 0.9 (Debian 13).

The reference record was written on Debian 12 by
``python -m foamsim.crosscheck_fem --fresh --out tests/fem_reference/data/cross_release_debian12.json``
from the shipped meshes in ``tests/fem_reference/data`` (gmsh 4.8.4). On Debian 12 this test
checks that nothing drifted; on Debian 13 it is the cross-release check: same mesh ->
round-off agreement; a fresh mesh from the other gmsh -> agreement within the FEM's own
discretisation-error estimate.
"""
import json

import numpy as np
import pytest

from fem_reference import compat
from studies import fem_crosscheck as crosscheck

REF = json.loads((crosscheck.DATA / "cross_release_debian12.json").read_text())


def _release():
    return open("/etc/debian_version").read().strip().split(".")[0]


def test_the_release_runs_its_own_compat_branch():
    """0.9 branches run on Debian 13 and 0.5.2 ones on 12: no branch passes unreached."""
    import dolfinx
    print(f"Debian {_release()}: dolfinx {dolfinx.__version__}, compat.NEW = {compat.NEW}")
    expected = {"12": ((0, 5), False), "13": ((0, 9), True)}
    if _release() in expected:
        ver, new = expected[_release()]
        assert compat.VERSION == ver and compat.NEW is new


@pytest.fixture(scope="module")
def here():
    return crosscheck.run(fresh=True)


def test_reference_was_made_on_debian_12():
    assert REF["versions"]["dolfinx"] == "0.5.2" and REF["versions"]["debian"].startswith("12")
    assert REF["h"] == crosscheck.H and REF["level"] == crosscheck.LEVEL


@pytest.mark.parametrize("case", sorted(crosscheck.CASES))
def test_shipped_mesh_same_answer(here, case):
    a, b = here["shipped"][case], REF["shipped"][case]
    assert a["dofs"] == b["dofs"]
    worst = {k: crosscheck.relative_difference(a[k], b[k])
             for k in (*crosscheck.SENSOR_KEYS, "radius", "pressure")}
    print(f"{case}: dolfinx {here['versions']['dolfinx']} vs 0.5.2, max relative difference "
          + ", ".join(f"{k} {v:.1e}" for k, v in worst.items()))
    assert max(worst.values()) < 1e-6, worst
    if case == "hex7_sleeve":      # the comparison sees real contact, not zeros
        assert np.abs(np.array(b["contact_force"])).max() > 0.1


def test_shipped_mesh_same_loadcell(here):
    a, b = here["shipped"]["loadcell"], REF["shipped"]["loadcell"]
    ka, kb = np.array(a["k_module"]), np.array(b["k_module"])
    rel = np.abs(ka - kb) / np.abs(kb)
    print(f"k(s) {ka} vs {kb} N/mm: max relative difference {rel.max():.1e}; "
          f"k_m {a['k_membrane']:.6f} vs {b['k_membrane']:.6f}")
    assert rel.max() < 1e-4
    assert abs(a["k_membrane"] - b["k_membrane"]) < 1e-4 * b["k_membrane"]


@pytest.mark.parametrize("case", sorted(crosscheck.CASES))
def test_fresh_mesh_within_mesh_error(here, case):
    """Each side's strain is within e(h) of the converged one, so the two differ by <= 2 e(h)
    (e from convergence.error_estimate)."""
    a, b = here["fresh"][case], REF["fresh"][case]
    e = here["fresh_error_estimate"]["membrane_strain_abs"]
    d = {k: float(np.abs(np.array(a[k]) - np.array(b[k])).max())
         for k in ("membrane_strain", "surface_strain")}
    f = {k: crosscheck.relative_difference(a[k], b[k]) for k in ("hoop_force", "contact_force")}
    print(f"{case} fresh: gmsh {here['versions']['gmsh']} vs {REF['versions']['gmsh']}, dofs "
          f"{a['dofs']} vs {b['dofs']}; strain |diff| {d} (2 e(h) = {2 * e:.1e}); "
          f"force relative diff {f}")
    assert max(d.values()) <= 2 * e


def test_sleeve_contact_is_reported(here):
    """The sleeve's penalty contact on the outer modules is reported per module; it acts
    between the bonded sensor points, so the sensor arcs' squeeze holds only the patches."""
    r = here["shipped"]["hex7_sleeve"]
    sc = np.array(r["sleeve_contact_force"])
    extra = np.array(r["squeeze_force"]) - np.array(r["contact_force"])
    print(f"sleeve penalty contact per module {np.round(sc, 3)} N; arc squeeze beyond the "
          f"patches: max {np.abs(extra).max():.2e} N")
    assert sc[0] == 0 and np.all(sc[1:] > 0.5)
