"""The paper-sheet study's parts: its states and the comparison's plumbing (the FEM runs
themselves are covered by tests/fem_reference)."""
import json
import subprocess
import sys
import warnings

import numpy as np

from comparisons.paper_sheet import STATES, compare_state, sheet_states
from comparisons.bound.quantities import spring_quantities
from spring_model.layout import bent_levels, sheet
from spring_model.network import network_for
from spring_model.params import default_params
from spring_model.equilibrium import solve_equilibrium

PARAMS = default_params()


def test_states_are_bent_and_both_consensus_end_states():
    st = sheet_states(3, 2, PARAMS)
    assert tuple(st) == STATES
    np.testing.assert_array_equal(st["bent"]["levels"], bent_levels(sheet(3, 2)))
    for law in ("communication", "proprioceptive"):
        s = st[law]
        assert s["stop_reason"] == "disagreement below stop fraction" and s["iterations"] > 0
        assert np.all((s["levels"] >= 0) & (s["levels"] <= 1))
        # consensus moved the sheet away from bent
        assert np.abs(s["levels"] - st["bent"]["levels"]).max() > 0.05


def _record_from_spring_model(levels):
    """A fem.json-shaped record of the spring model's own answer (plumbing only)."""
    lay = sheet(3, 2)
    net = network_for(lay, PARAMS, levels)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        x = solve_equilibrium(net, levels, PARAMS).x
    q = spring_quantities(x, net, levels, PARAMS)
    P = x[net.perimeter]
    mods = []
    for m in range(lay.n_modules):
        sens = [{"index": j, "position": P[m, j].tolist(),
                 "membrane_strain": float(q["membrane_strain"][m, j]),
                 "hoop_force": float(q["hoop_force"][m, j]),
                 "contact_force": float(np.nan_to_num(q["contact_force"][m, j])),
                 "squeeze_force": float(q["squeeze_force"][m, j])} for j in range(6)]
        mods.append({"center": x[net.centre][m].tolist(), "radius": float(q["radius"][m]),
                     "pressure": 0.0, "sensors": sens})
    return {"modules": mods}


def test_comparison_is_zero_against_itself_and_sees_a_planted_error():
    levels = bent_levels(sheet(3, 2))
    rec = _record_from_spring_model(levels)
    c = compare_state(3, 2, levels, rec, PARAMS)
    for q in ("radius", "membrane_strain", "hoop_force", "contact_force", "squeeze_force"):
        assert c["errors"][q]["all"]["max"] < 1e-9, q
    rec = json.loads(json.dumps(rec))
    rec["modules"][1]["sensors"][4]["membrane_strain"] += 0.01
    c = compare_state(3, 2, levels, rec, PARAMS)
    e = c["errors"]["membrane_strain"]
    assert abs(e["all"]["max"] - 0.01) < 1e-9
    assert c["fem_range"]["membrane_strain"][1] >= c["fem_range"]["membrane_strain"][0]


def test_command_refuses_a_bad_sheet_before_computing(tmp_path):
    out = tmp_path / "o"
    p = subprocess.run([sys.executable, "-m", "foamsim.paper_sheet", "--sheets", "19by11",
                        "--out", str(out)], capture_output=True, text=True)
    assert p.returncode == 2
    assert p.stderr.strip().splitlines() == [
        "foamsim: error: --sheets '19by11': expected CxR with whole numbers, e.g. 19x11"]
    assert not out.exists() and list(tmp_path.iterdir()) == []
