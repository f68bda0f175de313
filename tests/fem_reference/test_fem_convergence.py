"""Observed convergence order of the sensor strains under h, h/2, h/4 (two bonded modules)."""
from studies.fem_convergence import convergence_study

# Expected order 2: the sector strain is an average of the P1 gradient over a patch, a linear
# functional of the solution, whose error goes as h^2 (duality) while the pointwise gradient
# goes as h. Tolerance 0.35 for meshes not yet fully asymptotic (measured 1.77, Debian 12).
EXPECTED_ORDER, ORDER_TOL = 2.0, 0.35


def test_sensor_strain_convergence_order():
    r = convergence_study("sheet:2x1", level=0.5, h=1.0)
    print(f"dofs {r['dofs']}, observed order {r['order']:.2f} (per sensor of module 0: "
          f"{[round(o, 2) for o in r['order_per_sensor'][0]]}), estimated error at h = 1: "
          f"{r['error_estimate_max'][0]:.2e} ({r['error_estimate_relative'][0]:.1e} relative)")
    assert abs(r["order"] - EXPECTED_ORDER) < ORDER_TOL, f"observed order {r['order']:.2f}"
    assert r["error_estimate_relative"][0] < 1e-2
