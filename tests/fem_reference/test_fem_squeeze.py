"""The FEM's normal squeeze at a sensor against a force balance: one module pressed between
two rigid plates by a known force F feels F through the sensor facing each plate and nothing
elsewhere; where only a bonded patch touches, the squeeze is the patch's normal force."""
import numpy as np
import pytest
from mpi4py import MPI

from studies.fem_crosscheck import DATA
from fem_reference.gas import gas_amount
from fem_reference.material import DEPTH, P_ATM
from fem_reference.results import outer_polygons, sensor_values
from fem_reference.run import build_model, run_configuration
from spring_model.layout import single


def test_plates_squeeze_the_facing_sensors_by_the_plate_force():
    from dolfinx import fem
    model = build_model(single(), h=1.5, plates=True)
    s = 0.5
    model.solve([s])
    cur = outer_polygons(model)[0][1]
    xr, xl = cur[:, 0].max(), cur[:, 0].min()
    G = gas_amount([s]) * P_ATM * model.A0
    # 0.5 mm travel: the flat contact (half-width ~ sqrt(2 R delta/2) ~ 4 mm) stays inside
    # the 24 deg sensor arc (half-width ~ 7.6 mm at this radius)
    for d in (0.25, 0.5):
        model.x_right.value, model.x_left.value = xr - d / 2, xl + d / 2
        model.solve_fixed(G)
    F = DEPTH * MPI.COMM_WORLD.allreduce(fem.assemble_scalar(model.plate_force_form),
                                         op=MPI.SUM)
    q = sensor_values(model)["squeeze_force"][0]
    print(f"plate force {F:.5f} N, squeeze per sensor {np.round(q, 6)}")
    assert F > 0.1
    assert q[0] == pytest.approx(F, rel=1e-6)
    assert q[3] == pytest.approx(F, rel=1e-3)       # the left plate (mesh not mirror-exact)
    assert np.abs(q[[1, 2, 4, 5]]).max() < 1e-9


def test_bonded_patch_only_squeeze_is_the_patch_force():
    rec, model = run_configuration("hex7", [0.5, 0.9, 0.5, 0.5, 0.5, 0.5, 0.5], h=1.5,
                                   mesh_file=DATA / "hex7.msh")
    assert model.contact is None                      # no overlap: no penalty contact
    for m in rec["modules"]:
        for sn in m["sensors"]:
            assert sn["squeeze_force"] == sn["contact_force"]
    # the inflated module 1 squeezes the centre module through sensor 0
    assert rec["modules"][0]["sensors"][0]["squeeze_force"] > 0.1
