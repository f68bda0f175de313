"""Observed convergence order of the sensor strains under h, h/2, h/4 (two bonded modules)."""
from fem_reference.convergence import convergence_study


def test_sensor_strain_convergence_order():
    r = convergence_study("sheet:2x1", level=0.5, h=1.0)
    print(f"dofs {r['dofs']}, observed order {r['order']:.2f} (per sensor of module 0: "
          f"{[round(o, 2) for o in r['order_per_sensor'][0]]}), estimated error at h = 1: "
          f"{r['error_estimate_max'][0]:.2e} ({r['error_estimate_relative'][0]:.1e} relative)")
    assert r["order"] > 1.3, f"observed order {r['order']:.2f}"
    assert r["error_estimate_relative"][0] < 1e-2
