import math
import os

import meshio
import numpy as np
import pytest

from meshes.builder import build_mesh, cache_dir, spec_hash
from meshes.geometry import (SLEEVE, SLEEVE_INNER, SLEEVE_OUTER, arc_tag, base, cavity_tag, contact_list, patch_tag,
                             sector_tag, spec_for_layout)
from spring_model.errors import InputError
from spring_model.layout import parse_layout


def _read(spec):
    m = meshio.read(build_mesh(spec))
    tri = m.cells_dict["triangle"]
    ctag = m.cell_data_dict["gmsh:physical"]["triangle"]
    lines = m.cells_dict["line"]
    ltag = m.cell_data_dict["gmsh:physical"]["line"]
    return m, tri, ctag, lines, ltag


def _tri_area(p, t):
    a, b, c = p[t[:, 0], :2], p[t[:, 1], :2], p[t[:, 2], :2]
    return 0.5 * np.abs((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0])


@pytest.mark.parametrize("layout,sleeve", [("single", False), ("hex7", False), ("hex7", True),
                                           ("sheet:3x2", False)])
def test_tags_complete(layout, sleeve):
    lay = parse_layout(layout)
    spec = spec_for_layout(lay, sleeve=sleeve, h=1.5)
    m, tri, ctag, lines, ltag = _read(spec)
    cells, facets = set(ctag.tolist()), set(ltag.tolist())
    for i in range(lay.n_modules):
        assert base(i) in cells
        assert cavity_tag(i) in facets
        for j in range(6):
            assert sector_tag(i, j) in cells, (i, j)
            assert arc_tag(i, j) in facets, (i, j)
    contacts = contact_list(spec)
    assert {patch_tag(i, j) for i, j, _ in contacts} == {t for t in cells if 10 <= t % 1000 < 16}
    assert (SLEEVE in cells) == sleeve
    assert ({SLEEVE_INNER, SLEEVE_OUTER} <= facets) == sleeve
    n_touch = int((lay.neighbour >= 0).sum()) // 2
    assert sum(nb >= 0 for *_, nb in contacts) == n_touch


def test_geometry_matches_spring_model_packing():
    lay = parse_layout("hex7")
    spec = spec_for_layout(lay, h=1.5)
    m, tri, ctag, lines, ltag = _read(spec)
    p = m.points[:, :2]
    c = spec.centres_mm()
    for i in range(7):
        cav = lines[ltag == cavity_tag(i)].ravel()
        r = np.linalg.norm(p[cav] - c[i], axis=1)
        np.testing.assert_allclose(r, spec.r_in, rtol=1e-9)
        # sensor arc j is centred on 60 deg * j and has the documented angle
        for j in range(6):
            seg = lines[ltag == arc_tag(i, j)]
            ang = np.arctan2(*(p[seg.ravel()] - c[i]).T[::-1])
            mid = math.radians(60 * j)
            off = (ang - mid + math.pi) % (2 * math.pi) - math.pi
            assert np.abs(off).max() <= math.radians(spec.sensor_arc_deg) / 2 + 1e-9
            L = np.linalg.norm(p[seg[:, 1]] - p[seg[:, 0]], axis=1).sum()
            assert L == pytest.approx(spec.r_out * math.radians(spec.sensor_arc_deg), rel=2e-3)
    # membrane area of each module equals the ring area (polygonal approximation)
    A = _tri_area(m.points, tri)
    for i in range(7):
        sel = (ctag // 1000 - 1 == i) & (ctag % 1000 < 10)
        assert A[sel].sum() == pytest.approx(math.pi * (spec.r_out ** 2 - spec.r_in ** 2), rel=5e-3)
    # centre spacing: touching modules are 2 r_out + gap apart
    assert np.linalg.norm(c[1] - c[0]) == pytest.approx(2 * spec.r_out + spec.gap)


def test_refinement_at_contacts():
    spec = spec_for_layout(parse_layout("sheet:2x1"), h=1.5)
    m, tri, ctag, *_ = _read(spec)
    A = _tri_area(m.points, tri)
    patch = ctag % 1000 >= 10
    assert np.sqrt(2 * A[patch]).max() < 0.6 * np.sqrt(2 * A[~patch]).mean()


def test_meshio_round_trip(tmp_path):
    spec = spec_for_layout(parse_layout("hex7"), sleeve=True, h=1.5)
    path = build_mesh(spec)
    m = meshio.read(path)
    out = tmp_path / "copy.msh"
    meshio.write(out, m, file_format="gmsh22", binary=False)   # meshio 5.0 cannot write msh4.1 physical tags back
    m2 = meshio.read(out)
    np.testing.assert_array_equal(m.points, m2.points)
    for k in ("triangle", "line"):
        np.testing.assert_array_equal(m.cells_dict[k], m2.cells_dict[k])
        np.testing.assert_array_equal(m.cell_data_dict["gmsh:physical"][k],
                                      m2.cell_data_dict["gmsh:physical"][k])


def test_cache_keyed_by_parameters(tmp_path, monkeypatch):
    monkeypatch.setenv("FOAMSIM_MESH_CACHE", str(tmp_path))
    lay = parse_layout("single")
    a = spec_for_layout(lay, h=1.5)
    p1 = build_mesh(a)
    t1 = os.stat(p1).st_mtime_ns
    assert build_mesh(a) == p1 and os.stat(p1).st_mtime_ns == t1      # reused
    b = spec_for_layout(lay, h=1.0)
    assert spec_hash(b) != spec_hash(a) and build_mesh(b) != p1
    assert p1.parent == cache_dir() == tmp_path
    assert not list(tmp_path.glob("*.tmp*")) and not list(tmp_path.glob("tmp*"))


def test_layout_file(tmp_path):
    f = tmp_path / "tri.csv"
    f.write_text("x,y\n0,0\n1,0\n0.5,0.8660254037844386\n")
    lay = parse_layout(str(f))
    spec = spec_for_layout(lay, h=1.5)
    m, tri, ctag, *_ = _read(spec)
    assert len(contact_list(spec)) == 3
    assert {t // 1000 - 1 for t in set(ctag.tolist())} == {0, 1, 2}


@pytest.mark.parametrize("kw,word", [({"h": 3.0}, "mesh size"), ({"h": -1.0}, "h"),
                                     ({"h": 1.0, "sensor_arc_deg": 5.0}, "sensor_arc_deg")])
def test_bad_mesh_parameters_raise(kw, word):
    with pytest.raises(InputError, match=word):
        spec_for_layout(parse_layout("single"), **kw)


def test_sleeve_needs_cluster():
    with pytest.raises(InputError, match="sleeve"):
        spec_for_layout(parse_layout("single"), sleeve=True)


def test_points_in_polygon():
    from meshes.geometry import points_in_polygon
    sq = np.array([[0, 0], [2, 0], [2, 2], [0, 2]], float)
    pts = np.array([[1, 1], [3, 1], [1, -0.1], [1.9, 1.9], [-1, 1]])
    assert points_in_polygon(pts, sq).tolist() == [True, False, False, True, False]
