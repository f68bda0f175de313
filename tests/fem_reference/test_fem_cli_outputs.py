"""foamsim fem: outputs, one-line errors with exit status 2 and no partial files."""
import json

import numpy as np
import pytest
import pyvista

from foamsim.cli import main as foamsim_main
from fem_reference.problem import Options
from fem_reference.run import run_configuration
from spring_model.errors import ConvergenceError


def run_fem(argv):
    """``foamsim fem ARGV``: its exit status."""
    return foamsim_main(["fem", *argv])


def _args(*argv):
    return list(argv)


def test_fem_writes_json_xdmf_png(tmp_path, capsys):
    out = tmp_path / "run"
    rc = run_fem(_args("--layout", "sheet:2x1", "--setpoints", "0.4", "--mesh-size", "1.5",
                       "--out", str(out)))
    assert rc == 0
    rec = json.loads((out / "fem.json").read_text())
    for k in ("converged", "dofs", "seconds", "load_steps", "max_overlap", "modules"):
        assert k in rec
    assert rec["converged"] is True and len(rec["modules"]) == 2
    m = rec["modules"][1]
    assert set(m) >= {"id", "level", "center", "radius", "pressure", "sensors"}
    assert [s["index"] for s in m["sensors"]] == list(range(6))
    assert set(m["sensors"][0]) >= {"index", "membrane_strain", "hoop_force", "contact_force"}
    assert m["sensors"][3]["contact_force"] != 0 and m["sensors"][0]["contact_force"] == 0
    xdmf = (out / "fem.xdmf").read_text()
    for name in ("displacement", "green_lagrange_strain", "max_principal_strain",
                 "cauchy_stress", "pressure"):
        assert f'Name="{name}"' in xdmf
    assert (out / "fem.h5").stat().st_size > 0
    blocks = pyvista.get_reader(str(out / "fem.xdmf")).read()   # VTK (ParaView) reads it
    assert blocks.n_blocks >= 6
    assert rec["mesh_error_estimate"]["membrane_strain_abs"] > 0
    assert (out / "fem_strain.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize("argv,word", [
    (("--layout", "single", "--setpoints", "1.5"), "level"),
    (("--layout", "single", "--setpoints", "0.5", "--mesh-size", "5"), "mesh"),
    (("--layout", "sheet:0x3", "--setpoints", "0.5"), "sheet"),
    (("--layout", "single", "--setpoints", "0.5", "--sleeve"), "sleeve"),
])
def test_bad_input_exits_2_with_one_line(tmp_path, capsys, argv, word):
    out = tmp_path / "run"
    assert run_fem(_args(*argv, "--out", str(out))) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("foamsim: error:") and word in err
    assert not out.exists() and not list(tmp_path.iterdir())


def test_disconnected_layout_is_refused(tmp_path):
    f = tmp_path / "apart.csv"
    f.write_text("x,y\n0,0\n3,0\n")
    out = tmp_path / "run"
    assert run_fem(_args("--layout", str(f), "--setpoints", "0.5", "--out", str(out))) == 2
    assert not out.exists()


def test_failed_newton_names_load_step_and_level():
    with pytest.raises(ConvergenceError, match=r"load step 1 .*levels reached \[0\]"):
        run_configuration("single", [1.0], h=1.5,
                          options=Options(max_iterations=1, dt_min=0.2))


def test_overlap_detection_on_synthetic_polygons():
    from fem_reference.results import _centre_radius, _inside_depth
    th = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    circ = np.column_stack([np.cos(th), np.sin(th)]) * 10.0
    other = circ + [19.0, 0.0]          # overlaps the first by 1 mm
    assert _inside_depth(other, circ).max() == pytest.approx(1.0, abs=2e-3)
    assert _inside_depth(circ + [21.0, 0.0], circ).max() == 0.0
    assert _inside_depth(circ * 1.1, circ, outside=True).max() == pytest.approx(1.0, abs=2e-3)
    c, r = _centre_radius(circ + [3.0, -2.0])
    np.testing.assert_allclose(c, [3.0, -2.0], atol=1e-9)
    assert r == pytest.approx(10.0, rel=1e-3)


def test_sleeve_contact_keeps_modules_inside_the_sleeve():
    # without contact the inflated modules pass through the sleeve: detected, marked invalid
    bare, _ = run_configuration("sheet:2x1", [0.3, 0.3], h=1.5, sleeve=True, contact=False)
    assert bare["contact"] is False
    assert bare["max_overlap"] > 1.0 and bare["overlap_valid"] is False
    rec, model = run_configuration("sheet:2x1", [0.3, 0.3], h=1.5, sleeve=True)
    assert rec["sleeve"] is True and rec["contact"] is True
    print(f"overlap without contact {bare['max_overlap']:.3g} mm, with {rec['max_overlap']:.3g} mm")
    assert rec["max_overlap"] < rec["overlap_tolerance"] and rec["overlap_valid"] is True
    assert model.contact.active > 0 and model.contact.max_penetration < 0.02
    # the sleeve squeezes: pressures above the free modules' pressure at the same level
    free, _ = run_configuration("sheet:2x1", [0.3, 0.3], h=1.5)
    assert all(m["pressure"] > f["pressure"] for m, f in zip(rec["modules"], free["modules"]))
    # the sleeve pulls on the bonded outer sensors: nonzero patch forces there
    assert any(s["contact_force"] != 0 for s in rec["modules"][0]["sensors"]
               if s["index"] in (1, 2, 3, 4, 5))


def test_sleeve_rest_length_stands_on_the_hardware_radius():
    """The sleeve band is at rest around modules at the hardware radius r(s) of its rest
    levels (27 mm at 0, 38.5 mm at 0.5), times the fabric's rest factor: no spring-model
    input."""
    from fem_reference.hardware import SleeveFabric
    from fem_reference.problem import sleeve_rest_stretch
    from meshes.geometry import spec_for_layout
    from spring_model.layout import parse_layout
    spec = spec_for_layout(parse_layout("hex7"), sleeve=True, h=1.0)
    R_ref = spec.r_out + spec.gap / 2
    fab = SleeveFabric()
    assert sleeve_rest_stretch(spec, fab) == pytest.approx(27.0 / R_ref)
    assert sleeve_rest_stretch(spec, fab, np.full(7, 0.5)) == pytest.approx(38.5 / R_ref)
    loose = SleeveFabric(rest_factor=1.1)
    assert sleeve_rest_stretch(spec, loose, np.full(7, 0.5)) == pytest.approx(1.1 * 38.5 / R_ref)
