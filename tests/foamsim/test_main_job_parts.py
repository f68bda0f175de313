"""Parts of the main job: the self-contained index.html, the diagnosis section (synthetic
data diagnosed blind: where, which effect, how far)."""
import re

from foamsim.html import markdown_to_html
from foamsim.sections.diagnosis import diagnosis_section
from spring_model.params import default_params


def test_index_html_is_self_contained_with_relative_links():
    md = ("# Title\n\nSome **bold** and `code`.\n\n| a | b |\n|---|---|\n| 1 | 2 |\n\n"
          "- item one\n- item [two](demo/index.html)\n\n![fig](validation/fig4b.png)\n")
    h = markdown_to_html(md, "t")
    assert h.startswith("<!DOCTYPE html>") and "<h1>Title</h1>" in h
    assert "<strong>bold</strong>" in h and "<code>code</code>" in h
    assert "<th>a</th>" in h and "<td>2</td>" in h and h.count("<li>") == 2
    assert '<img src="validation/fig4b.png"' in h and '<a href="demo/index.html">' in h
    srcs = re.findall(r'(?:src|href)="([^"]+)"', h)
    assert srcs and not [s for s in srcs if "://" in s or s.startswith("/")]


def test_diagnosis_section_names_where_which_and_how_far(tmp_path):
    lines, summary = diagnosis_section(tmp_path, default_params(), None, render_png=False)
    text = "\n".join(lines)
    for word in ("**where**", "**which effect**", "**how far**", "SYNTHETIC"):
        assert word in text
    assert sorted(summary["selected_effects"]) == ["leak", "transient"] == sorted(summary["truth"])
    assert summary["heldout_rms"][1] < summary["heldout_rms"][0]
    assert (tmp_path / "diagnosis.json").stat().st_size > 0


def test_fem_section_renders_the_sensors_measure(tmp_path, monkeypatch):
    import json

    from comparisons.bound.configs import Config
    from foamsim.sections import fem
    cfg = Config("test_pair", "test", "sheet:2x1", (0.5, 0.5), False)
    monkeypatch.setattr(fem, "_fem_config", lambda: cfg)
    monkeypatch.setenv("FOAMSIM_FEM_CACHE", str(tmp_path / "cache"))
    (tmp_path / "out").mkdir()
    lines, summary = fem.fem_section(tmp_path / "out", default_params(), None, h=1.5)
    assert summary["source"] == "computed now" and summary["config"] == "test_pair"
    # a second call reads the shared result cache (what the bound run fills in the main job)
    _, again = fem.fem_section(tmp_path / "out", default_params(), None, h=1.5, render=False)
    assert again["source"] == "from the result cache"
    tmp_path = tmp_path / "out"
    rec = json.loads((tmp_path / "fem.json").read_text())
    lo, hi = summary["membrane_strain_range"]
    ms = [s["membrane_strain"] for m in rec["modules"] for s in m["sensors"]]
    assert (lo, hi) == (min(ms), max(ms)) and hi > lo
    assert (tmp_path / "fem_sensors.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert any("fem/fem_sensors.png" in ln for ln in lines)


def test_validation_section_shows_every_reading_with_its_verdicts():
    from foamsim.sections.validation import validation_section
    from studies.validation import run_validation
    rec = run_validation(default_params()).record
    lines = validation_section(rec, ["a.png", "b.png", "c.png"])
    rows = {ln.split("|")[1].strip(): [c.strip() for c in ln.split("|")[2:-1]]
            for ln in lines if ln.startswith("| vector") or ln.startswith("| magnitude")
            or ln.startswith("| squeeze")}
    assert set(rows) == {"magnitude (default)", "vector", "squeeze"}
    # (a) (b) (c) (d) verdicts at linear, A = 1.3 (numbers pinned in test_headline_numbers)
    assert [rows["vector"][i] for i in (1, 3, 5, 7)] == ["no", "yes", "no", "no"]
    assert [rows["magnitude (default)"][i] for i in (1, 3, 5, 7)] == ["yes", "no", "yes", "no"]
    assert [rows["squeeze"][i] for i in (1, 3, 5, 7)] == ["no", "no", "no", "no"]
    assert rows["vector"][0] == "+7.54 / -0.671 / +10.9"
    assert rows["magnitude (default)"][0] == "+15.5 / -24.4 / -13.7"


def test_background_bound_run_reports_its_failure_and_leaves_nothing(tmp_path):
    import sys
    import time

    import pytest

    from foamsim.sections.bound import BackgroundCompare
    from spring_model.errors import ConvergenceError
    bg = BackgroundCompare("", command=[sys.executable, "-c",
                                        "import sys; print('FEM: no equilibrium at x'); "
                                        "sys.exit(3)"])
    with pytest.raises(ConvergenceError, match="exit 3.*no equilibrium at x"):
        bg.result()
    d = bg.dir
    bg.close()
    assert not d.exists()
    # a running child is stopped by close (the main job's exit path, signals included)
    bg = BackgroundCompare("", command=[sys.executable, "-c", "import time; time.sleep(120)"])
    t = time.monotonic()
    bg.close()
    assert bg.p.poll() is not None and time.monotonic() - t < 25 and not bg.dir.exists()


def test_bound_section_states_the_references_own_uncertainty():
    """The full result's reference uncertainty, worst-sleeved discretisation error and
    undetermined parameters reach the main job's bound section (from a constructed record)."""
    from foamsim.sections.bound import _reference_lines
    rec = {"reference_uncertainty": {"status": "embedded", "quantities": {
               "hoop_force": {"largest": 9.9, "ratio_to_bound": 1.7,
                              "uncertain_inputs": [{"input": "fabric_k_f"}, {"input": "wall"}]},
               "radius": {"largest": 0.06, "ratio_to_bound": 0.01, "uncertain_inputs": []}}},
           "fem_discretisation_error": {"worst_sleeved": {
               "status": "embedded", "configuration": {"id": "c", "h_values": [2, 1, 0.5]},
               "quantities": {"a": {"ratio_to_bound": 0.02}, "b": {"ratio_to_bound": None}}}},
           "calibrated_parameters": {"undetermined": ["k_internal_min"],
                                     "at_floor": {"uniform": ["k_internal_min"], "b": []}},
           "folds": [{}, {}]}
    text = "\n".join(_reference_lines(rec))
    assert "At the floor k_internal_min = k_membrane (paper Fig. 2e) in 1 of 2 folds" in text
    assert "hoop_force (fabric_k_f, wall: up to 9.9, 1.70 x the bound)" in text
    assert "radius" not in text
    assert "at most 0.020 x the bound" in text and "h = 2, 1, 0.5 mm" in text
    assert "k_internal_min" in text
    assert _reference_lines({}) == []


def test_validation_section_shows_the_pneumatic_preset_beside_the_defaults():
    from foamsim.sections.validation import validation_section
    from spring_model.params import load_params
    from studies.validation import run_validation
    rec = run_validation(default_params()).record
    prec = run_validation(load_params("pneumatic")).record
    lines = validation_section(rec, ["a.png", "b.png", "c.png"],
                               presets=[("pneumatic", prec, "p.png")])
    rows = [ln for ln in lines if ln.startswith("| preset `pneumatic`: ")]
    assert len(rows) == 3                         # every reading of the pneumatic preset
    # the table is one block: no line between its first row and the preset's last
    first = next(i for i, ln in enumerate(lines) if ln.startswith("| reading"))
    last = max(i for i, ln in enumerate(lines) if ln.startswith("| preset"))
    assert all(ln.startswith("|") for ln in lines[first:last + 1])
    assert any("(validation/p.png)" in ln for ln in lines)


def test_models_side_by_side_reads_both_records():
    from foamsim.sections.bound import SIDE_BY_SIDE, models_side_by_side
    def rec(scale, mode):
        return {"bound": {"withheld": {q: {"max": scale * (i + 1), "rms_relative": scale / 10}
                                       for i, q in enumerate(SIDE_BY_SIDE)}},
                "output_headline": {"compression": mode, "A": 1.3, "max": 2.0 * scale,
                                    "rms_relative": 0.5 * scale}}
    rows = models_side_by_side(rec(1.0, "magnitude"), rec(0.25, "squeeze"))
    assert rows[2] == "| radius | 1 | 0.1 | 0.25 | 0.025 |"
    assert rows[-1] == "| Eq. (1) output (magnitude / squeeze, A = 1.3) | 2 | 0.5 | 0.5 | 0.125 |"
