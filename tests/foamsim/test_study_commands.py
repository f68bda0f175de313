"""The cached study commands (``python -m foamsim.reference_uncertainty``,
``.discretisation_check``, ``.plane_strain_check``): a bad --out is one line and exit status 2
with nothing written; a record that is up to date is reused without computing."""
import json

import pytest

from foamsim import discretisation_check, plane_strain_check, reference_uncertainty
from foamsim.outputs import exit_status

COMMANDS = (reference_uncertainty, discretisation_check, plane_strain_check)


@pytest.mark.parametrize("mod", COMMANDS, ids=lambda m: m.__name__.split(".")[-1])
def test_bad_out_is_one_line_and_status_2(mod, tmp_path, capsys):
    bad = tmp_path / "missing" / "x.json"
    assert exit_status(mod.main, ["--out", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("foamsim: error: --out")
    assert str(bad.parent) in err[0]
    assert not (tmp_path / "missing").exists()


def _current(mod):
    from comparisons.bound import compare, uncertainty
    from comparisons.bound.fem_sweep import code_version
    from studies.plane_strain_check import code_hash
    if mod is reference_uncertainty:
        return {"code_version": code_version(), "study_version": uncertainty.source_hash()}
    if mod is discretisation_check:
        return {"code_version": code_version(), "h": 1.0,
                "configuration": {"id": compare.DISC_WORST}}
    return {"code_hash": code_hash()}


@pytest.mark.parametrize("mod", COMMANDS, ids=lambda m: m.__name__.split(".")[-1])
def test_an_up_to_date_record_is_reused(mod, tmp_path, capsys, monkeypatch):
    out = tmp_path / "r.json"
    out.write_text(json.dumps(_current(mod)))
    assert exit_status(mod.main, ["--out", str(out)]) == 0
    assert "cached" in capsys.readouterr().err
    out.write_text("not json")                  # unreadable: recomputed (stopped here)

    class Stop(Exception):
        pass

    def stop(*a, **k):
        raise Stop
    targets = {reference_uncertainty: "comparisons.bound.uncertainty.run_study",
               discretisation_check: "comparisons.bound.discretisation.study",
               plane_strain_check: "studies.plane_strain_check.run_study"}
    monkeypatch.setattr(targets[mod], stop)
    with pytest.raises(Stop):
        mod.main(["--out", str(out)])
