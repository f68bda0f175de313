import math

import numpy as np
import pytest

from spring_model import layout as L
from spring_model.errors import InputError
from spring_model.network import (BOUNDARY, INTERNAL, MEMBRANE, SLEEVE, build_network,
                                  lattice_positions)


def test_hex7_numbering():
    lay = L.hex7()
    assert np.allclose(lay.centres[0], 0)
    for k in range(1, 7):
        ang = math.degrees(math.atan2(*lay.centres[k][::-1])) % 360
        assert ang == pytest.approx(60 * (k - 1))
        # outer module k touches the centre at its sensor pointing back, (k-1)+3
        assert lay.neighbour[k, (k - 1 + 3) % 6] == 0
        assert lay.neighbour[0, k - 1] == k


def test_sheet_numbering_and_symmetric_contacts():
    lay = L.sheet(4, 3)
    assert lay.n_modules == 12
    assert list(lay.rows) == [0] * 4 + [1] * 4 + [2] * 4
    assert lay.centres[4, 0] == pytest.approx(0.5)          # odd row shifted by one radius
    assert lay.centres[4, 1] == pytest.approx(math.sqrt(3) / 2)  # pitch r sqrt(3)
    m, j = np.nonzero(lay.neighbour >= 0)
    assert (lay.neighbour[lay.neighbour[m, j], (j + 3) % 6] == m).all()
    assert lay.neighbour[0, 0] == 1 and lay.neighbour[0, 1] == 4


def test_shared_nodes_and_counts():
    net = build_network(L.hex7())
    assert net.n_nodes == 7 + 42 - 12        # 12 contacts share a node
    assert (net.kind == INTERNAL).sum() == 42 and (net.kind == MEMBRANE).sum() == 42
    assert net.perimeter[0, 0] == net.perimeter[1, 3]
    x = lattice_positions(net, 30.0)
    # every perimeter node at distance r from its centre, and shared nodes coincide
    d = np.linalg.norm(x[net.perimeter] - x[net.centre][:, None], axis=-1)
    assert np.allclose(d, 30.0)


def test_outer_loop_and_sleeve_hex7():
    net = build_network(L.hex7(), sleeve=True, sleeve_radius=30.0)
    assert len(net.outer_edges) == 24 and len(net.boundary) == 24
    assert (net.kind[net.boundary] == BOUNDARY).all()
    assert net.on_sleeve.sum() == 18 and not net.on_sleeve[0].any()
    s = net.springs[net.kind == SLEEVE]
    x = lattice_positions(net, 30.0)
    seg = np.linalg.norm(x[s[:, 1]] - x[s[:, 0]], axis=1)
    # sleeve at rest on the initial lattice: rest lengths equal the segments
    assert np.allclose(seg, net.rest_fixed[net.kind == SLEEVE])
    assert seg.sum() == pytest.approx(6 * 3 * 30.0)     # hexagon of circumradius (and side) 3 r


def test_outer_loop_length_of_sheet():
    lay = L.sheet(5, 3)
    net = build_network(lay)
    x = lattice_positions(net, 1.0)
    # Each outer module contributes its free edges; the loop closes (consecutive edges share
    # nodes) and is counter-clockwise (positive area).
    e = net.springs[net.outer_edges]
    assert (e[:, 1] == np.roll(e[:, 0], -1)).all()
    p = x[e[:, 0]]
    area = 0.5 * np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1])
    assert area > 0


def test_link_mode_has_one_link_per_contact():
    lay = L.hex7()
    net = build_network(lay, attachment="link")
    assert net.n_nodes == 49
    assert (net.link >= 0).sum() == 24       # 12 contacts, seen from both sides


@pytest.mark.parametrize("spec, msg", [
    ("hexagon", "not single, hex7"),
    ("sheet:0x3", "at least 1 column"),
    ("sheet:axb", "whole numbers"),
])
def test_bad_layouts(spec, msg):
    with pytest.raises(InputError, match=msg):
        L.parse_layout(spec)


def test_layout_file_overlap_and_angle(tmp_path):
    f = tmp_path / "l.csv"
    f.write_text("x,y\n0,0\n0.5,0\n")
    with pytest.raises(InputError, match="overlapping centres"):
        L.parse_layout(str(f))
    f.write_text("x,y\n0,0\n0.97,0.2\n")
    with pytest.raises(InputError, match="multiple of 60"):
        L.parse_layout(str(f))
    f.write_text("x,y\n0,0\nnan,1\n")
    with pytest.raises(InputError, match="NaN"):
        L.parse_layout(str(f))
    f.write_text("x,y\n0,0\n1,0\n0.5,0.8660254037844386\n")
    lay = L.parse_layout(str(f))
    assert lay.neighbour[0, 0] == 1 and lay.neighbour[0, 1] == 2 and lay.neighbour[1, 2] == 2


def test_setpoints(tmp_path):
    lay = L.sheet(3, 4)
    assert np.allclose(L.parse_setpoints("bent", lay), (lay.rows + 1) / 4)
    assert np.allclose(L.parse_setpoints("0.25", lay), 0.25)
    f = tmp_path / "s.txt"
    f.write_text("\n".join(["0.5"] * 12))
    assert np.allclose(L.parse_setpoints(str(f), lay), 0.5)
    f.write_text("0.5\n")
    with pytest.raises(InputError, match="one per module"):
        L.parse_setpoints(str(f), lay)
    for bad in ("1.5", "-0.1", "nan"):
        with pytest.raises(InputError, match="expected a level in"):
            L.parse_setpoints(bad, lay)
    with pytest.raises(InputError, match="no rows"):
        L.parse_setpoints("bent", L.hex7())
