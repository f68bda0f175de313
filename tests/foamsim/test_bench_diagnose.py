"""The diagnosis benchmark runs its data sets as Dask tasks and resumes from rows.jsonl."""
import json

from foamsim import bench_diagnose


def test_wrong_base_bench_runs_a_set_on_the_cluster_and_resumes(tmp_path, capsys):
    out = tmp_path / "bench"
    assert bench_diagnose.main(["--bed", "wrong-base", "--sets", "1", "--first-seed", "15000",
                                "--workers", "1", "--out", str(out)]) == 0
    rows = [json.loads(ln) for ln in (out / "rows.jsonl").read_text().splitlines()]
    assert len(rows) == 1 and rows[0]["set"] == 0 and rows[0]["seed"] == 15000
    assert rows[0]["crash"] is None and rows[0]["predicted"]
    # the selection in short: the last step added nothing, and its candidates say why
    sel = rows[0]["selection"]
    assert sel[-1]["added"] is None and sel[-1]["candidates"]
    assert all(c["failed"] for c in sel[-1]["candidates"].values())
    added = [s["added"] for s in sel if s["added"] in bench_diagnose.NAMES]
    assert bench_diagnose._label(added) == rows[0]["predicted"]
    d = json.loads((out / "wrong_base.json").read_text())
    assert d["rows"] == rows
    # a second run finds the set done and starts no cluster
    assert bench_diagnose.main(["--bed", "wrong-base", "--sets", "1", "--first-seed", "15000",
                                "--workers", "1", "--out", str(out)]) == 0
    assert (out / "rows.jsonl").read_text().count("\n") == 1
