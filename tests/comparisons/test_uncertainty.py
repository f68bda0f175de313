"""The reference-uncertainty study's arithmetic (changes against the base, the
incompressible extrapolation, the sensor-definition change, which inputs get named beside the
bound), on constructed FEM records with known differences."""
import copy

import numpy as np
import pytest

from comparisons.bound import uncertainty as un
from comparisons.bound.configs import envelope
from spring_model.layout import DIRECTIONS, parse_layout
from spring_model.params import default_params

CFG = {c.id: c for c in envelope()}


def fem_record(layout="hex7", seed=0, contact=False):
    """A FEM record (fem.json layout) with seeded values on a lattice of radius 30 mm."""
    rng = np.random.default_rng(seed)
    lay = parse_layout(layout)
    R = 30.0
    mods = []
    for i, c in enumerate(lay.centres * 2 * R):
        sensors = [{"index": j, "position": list(c + R * DIRECTIONS[j]),
                    "membrane_strain": float(rng.uniform(0.0, 0.2)),
                    "surface_strain": float(rng.uniform(0.0, 0.2)),
                    "hoop_force": float(rng.uniform(1.0, 5.0)),
                    "contact_force": float(rng.uniform(0.0, 3.0)),
                    "squeeze_force": float(rng.uniform(-1.0, 3.0))} for j in range(6)]
        mods.append({"id": i, "center": list(c), "radius": R, "pressure": 0.005,
                     "sensors": sensors})
    return {"modules": mods, "contact": contact, "seconds": 1.0, "dofs": 10}


def test_a_change_is_measured_against_the_variants_own_base():
    c = CFG["uniform_0.5"]
    base = fem_record()
    var = copy.deepcopy(base)
    var["modules"][3]["sensors"][2]["hoop_force"] += 0.3
    var["modules"][0]["radius"] += 0.7
    wall = copy.deepcopy(base)
    wall["modules"][1]["sensors"][4]["membrane_strain"] += 0.01
    recs = {c.id: {"base": base, "k_f x0.5": var, "base h 1.5": base, "wall 1.5 mm": wall}}
    ch = un.changes(recs, [c], default_params())[c.id]
    kf = ch["k_f x0.5"]["change"]
    assert kf["hoop_force"] == pytest.approx(0.3)
    assert kf["radius"] == pytest.approx(0.7)
    assert kf["membrane_strain"] == 0.0 and kf["squeeze_force"] == 0.0
    assert kf["stretch_force"] > 0          # Eq. (1)'s stretch term follows the hoop force
    assert ch["wall 1.5 mm"]["change"]["membrane_strain"] == pytest.approx(0.01)
    assert ch["wall 1.5 mm"]["change"]["hoop_force"] == 0.0
    # the outer-surface strain definition, from the base record alone
    b = np.array([[s["membrane_strain"] for s in m["sensors"]] for m in base["modules"]])
    s = np.array([[s["surface_strain"] for s in m["sensors"]] for m in base["modules"]])
    sd = ch["sensor strain: outer-surface stretch"]["change"]
    assert sd["membrane_strain"] == pytest.approx(np.abs(s - b).max())
    assert sd["hoop_force"] is None


def test_incompressible_limit_is_the_line_in_compressibility_at_zero():
    """Q linear in x = (1 - 2 nu) / (1 + nu): the limit is Q at x = 0, exactly, and the fit
    residual is 0; a kinked Q shows a residual."""
    c = CFG["uniform_0.5"]
    base = fem_record(seed=1)
    x0 = un.compressibility(0.45)
    recs = {"base": base}
    for lab, nu in un.NU_STEPS:
        r = copy.deepcopy(base)
        r["modules"][2]["sensors"][1]["squeeze_force"] += 5.0 * (x0 - un.compressibility(nu))
        recs[lab] = r
    ch = un.changes({c.id: recs}, [c], default_params())[c.id]
    lim = ch["nu 0.5 (extrapolated)"]
    assert lim["change"]["squeeze_force"] == pytest.approx(5.0 * x0, rel=1e-9)
    assert lim["fit_residual"]["squeeze_force"] == pytest.approx(0.0, abs=1e-9)
    assert lim["change"]["radius"] == pytest.approx(0.0, abs=1e-12)
    recs["nu 0.465"]["modules"][0]["sensors"][0]["hoop_force"] += 0.2     # off the line
    ch = un.changes({c.id: recs}, [c], default_params())[c.id]
    assert ch["nu 0.5 (extrapolated)"]["fit_residual"]["hoop_force"] > 0.01
    assert un.compressibility(0.5) == 0.0


def test_penalty_variants_apply_only_with_contact():
    c = CFG["uniform_0.5"]
    base = fem_record(seed=2, contact=False)
    ch = un.changes({c.id: {"base": base, "penalty x10": fem_record(seed=3)}}, [c],
                    default_params())[c.id]
    assert ch["penalty x10"]["applicable"] is False
    assert "penalty" not in un.by_input({c.id: ch})
    sl = CFG["unequal_pair_sleeve"]
    base = fem_record(seed=2, contact=True)
    moved = copy.deepcopy(base)
    moved["modules"][5]["sensors"][0]["squeeze_force"] += 2.0
    ch = un.changes({sl.id: {"base": base, "penalty x10": moved}}, [sl], default_params())
    assert ch[sl.id]["penalty x10"]["change"]["squeeze_force"] == pytest.approx(2.0)


def test_sleeve_inputs_only_for_sleeved_configurations():
    assert not any(v.sleeve_only for v in un.variants_for(CFG["uniform_0.5"]))
    labels = {v.input for v in un.variants_for(CFG["unequal_pair_sleeve"])}
    assert {"sleeve_modulus", "sleeve_thickness", "sleeve_rest_perimeter"} <= labels
    assert {c.id for c in envelope()} >= set(un.CONFIG_IDS)
    # the three configurations of the study: uniform, a neighbour differing by >= 0.5, sleeved
    u, d, s = (CFG[i] for i in un.CONFIG_IDS)
    assert len(set(u.levels)) == 1
    assert max(d.levels) - min(d.levels) >= 0.5
    assert s.sleeve


def test_embed_names_inputs_above_a_fifth_of_the_bound():
    rec = {"code_version": "v1", "h": 2.0, "configurations": [{"id": "a"}],
           "by_input": {"nu": {"hoop_force": {"max": 0.5, "where": "a / nu 0.49"},
                               "radius": {"max": 0.1, "where": "a / nu 0.49"}},
                        "gap": {"hoop_force": {"max": 1.5, "where": "a / gap 0.5 mm"}}}}
    withheld = {"hoop_force": {"max": 5.0}, "radius": {"max": 1.0}}
    assert un.embed(None, withheld, "v1", "cmd")["status"] == "not run"
    assert un.embed(rec, withheld, "v2", "cmd")["status"].startswith("stale")
    e = un.embed(rec, withheld, "v1", "cmd")
    hf = e["quantities"]["hoop_force"]
    assert hf["largest_input"] == "gap" and hf["ratio_to_bound"] == pytest.approx(0.3)
    assert [u["input"] for u in hf["uncertain_inputs"]] == ["gap"]     # 1.5 > 1, 0.5 < 1
    assert e["quantities"]["radius"]["uncertain_inputs"] == []          # 0.1 < 0.2

