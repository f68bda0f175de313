"""Symmetries of the 7-module cluster (coarse mesh; the mesh itself is not symmetric, so
symmetric answers agree to the discretisation error, not to round-off)."""
import numpy as np

from fem_reference.run import run_configuration

H = 1.5


def _arr(rec, key):
    return np.array([[s[key] for s in m["sensors"]] for m in rec["modules"]])


def test_hex7_equal_levels_centre_sensors_equal():
    rec, _ = run_configuration("hex7", np.full(7, 0.5), h=H)
    e = _arr(rec, "membrane_strain")[0]
    f = _arr(rec, "contact_force")[0]
    spread = np.ptp(e) / np.mean(e)
    print(f"centre module strains {e}, relative spread {spread:.1e}")
    assert spread < 1e-3
    assert np.ptp(f) < 1e-2 * np.abs(f).max()   # patch force: coarser discretisation error
    # the six outer modules are equal too (rotations of each other)
    p = np.array([m["pressure"] for m in rec["modules"]])
    assert np.ptp(p[1:]) < 1e-4 * p[1:].mean()
    assert rec["max_overlap"] == 0.0 and rec["overlap_valid"]


def test_hex7_mirror_symmetric_levels_give_mirror_symmetric_answers():
    # mirror y -> -y maps module k (at 60 deg (k-1)) to 2 - k mod 6 and sensor j to -j
    s = np.array([0.5, 0.8, 0.3, 0.6, 0.4, 0.6, 0.3])
    mirror_mod = np.array([0, 1, 6, 5, 4, 3, 2])
    assert np.allclose(s, s[mirror_mod])
    rec, _ = run_configuration("hex7", s, h=H)
    e = _arr(rec, "membrane_strain")
    mirrored = e[mirror_mod][:, (-np.arange(6)) % 6]
    print(f"max mirror asymmetry of strains {np.abs(e - mirrored).max():.2e}")
    assert np.abs(e - mirrored).max() < 1e-3 * np.abs(e).max()
    p = np.array([m["pressure"] for m in rec["modules"]])
    np.testing.assert_allclose(p, p[mirror_mod], rtol=1e-4)
    c = np.array([m["center"] for m in rec["modules"]])
    np.testing.assert_allclose(c[mirror_mod] * [1, -1], c, atol=5e-3)   # [mm]
    assert "max_overlap" in rec and rec["max_overlap"] >= 0
