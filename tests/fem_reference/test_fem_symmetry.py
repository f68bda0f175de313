"""Symmetries of the 7-module cluster (coarse mesh; the mesh itself is not symmetric, so
symmetric answers agree to the discretisation error, not to round-off)."""
import numpy as np
import pytest

from fem_reference.results import OVERLAP_TOL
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
    assert rec["overlap_valid"] is (rec["max_overlap"] <= OVERLAP_TOL)
    assert rec["max_overlap"] <= OVERLAP_TOL      # no membrane contact beside the patches


def _circle(c, r, n=720):
    t = 2 * np.pi * np.arange(n) / n
    return np.asarray(c, float) + r * np.stack([np.cos(t), np.sin(t)], axis=1)


class _Comm:
    rank = 0
    bcast = staticmethod(lambda x, root=0: x)


def test_overlap_depths_by_hand(monkeypatch):
    """The overlap measure on constructed boundaries (no FEM solve). Depth inside a 4 mm
    square = the distance to its nearest edge. Two r = 10 mm 720-gons 19 mm apart: the
    point (10, 0) of one lies 1 mm inside the other's circle, cos(pi/720) mm inside its
    polygon (the edge through the vertex (9, 0)); 21 mm apart they do not touch. A sleeve of
    inner radius 27 mm about the origin: the point (29, 0) is 2 mm outside (to the vertex
    (27, 0))."""
    from types import SimpleNamespace

    from fem_reference import results
    sq = np.array([[0, 0], [4, 0], [4, 4], [0, 4]], float)
    pts = np.array([[1, 2], [2, 2], [3.5, 0.5], [5, 2], [2, -1], [6, 6]], float)
    np.testing.assert_allclose(results._inside_depth(pts, sq), [1, 2, 0.5, 0, 0, 0],
                               atol=1e-14)
    np.testing.assert_allclose(results._inside_depth(pts, sq, outside=True),
                               [0, 0, 0, 1, 1, 2 * np.sqrt(2)], atol=1e-14)

    def overlap(gap, sleeve):
        centres = np.array([[0.0, 0.0], [gap, 0.0]])
        polys = [(_circle(c, 10.0), _circle(c, 10.0)) for c in centres]
        if sleeve:
            polys.append((_circle((0, 0), 27.0), _circle((0, 0), 27.0)))
        monkeypatch.setattr(results, "outer_polygons", lambda model: polys)
        model = SimpleNamespace(M=2, comm=_Comm, spec=SimpleNamespace(
            r_out=10.0, centres_mm=lambda: centres))
        cs, rs, worst = results.geometry_and_overlap(model)
        np.testing.assert_allclose(cs, centres, atol=1e-12)
        return worst

    assert overlap(19.0, False) == pytest.approx(np.cos(np.pi / 720), rel=1e-12)
    assert overlap(21.0, False) == 0.0
    assert overlap(19.0, True) == pytest.approx(2.0, rel=1e-12)
    assert overlap(15.0, True) == pytest.approx(5 * np.cos(np.pi / 720), rel=1e-12)
