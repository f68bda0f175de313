"""foamsim paper-check writes its record and figures (a one-point design, no refinement)."""
import json

from foamsim.cli import main


def test_paper_check_writes_json_and_figures(tmp_path):
    out = tmp_path / "pc"
    assert main(["paper-check", "--points", "1", "--refine", "0", "--no-consensus",
                 "--out", str(out)]) == 0
    rec = json.loads((out / "paper_check.json").read_text())
    assert set(rec) >= {"design", "counts", "best", "default", "verdicts", "points"}
    assert set(rec["counts"]) == {"vector", "magnitude", "squeeze"}
    assert len(rec["points"]) == 1 and rec["design"]["n_points"] == 1
    # the default reading at the defaults, as foamsim validate reports it
    d = rec["default"]["vector"]
    assert abs(d["average_inflate"] - 2.48) < 0.01 and abs(d["average_deflate"] + 1.02) < 0.01
    for f in ("paper_check_statements.png", "paper_check_design.png"):
        assert (out / f).read_bytes()[:4] == b"\x89PNG"
