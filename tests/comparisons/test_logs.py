"""Measured-log reading: refusals name the offending rows; normalisation as the paper."""
import numpy as np
import pytest

from foamsim.cli import main as cli_main
from comparisons.logs import HEADER, normalise, parse_logs
from spring_model.errors import InputError

H = ",".join(HEADER)


def _good(trials=(0, 1), times=None, channels=((0, 0), (0, 1))):
    times = np.arange(0, 10, 0.5) if times is None else times
    rows = [H]
    for tr in trials:
        for t in times:
            for m, s in channels:
                rows.append(f"{tr},{t},{m},{s},{1000 + 10 * s + t}")
    return rows


def _text(rows):
    return "\n".join(rows) + "\n"


def test_good_log_parses_and_normalises_as_the_paper():
    logs = parse_logs(_text(_good()), 7)
    assert logs.trials == (0, 1) and logs.channels == ((0, 0), (0, 1))
    n = normalise(logs)
    c = n.channel(1, 0, 1)
    raw = logs.channel(1, 0, 1)
    r0 = raw.value[raw.time <= 5].mean()
    np.testing.assert_allclose(c.value, 100 * (raw.value - r0) / r0, rtol=1e-13)
    assert abs(c.value[c.time <= 5].mean()) < 1e-12


@pytest.mark.parametrize("edit, words", [
    (lambda r: ["trial,time,module,sensor,resistance"] + r[1:], "header"),
    (lambda r: r[:3] + ["0,abc,0,0,1000"] + r[3:], "non-numeric"),
    (lambda r: r[:3] + ["0,1.25,0,0,nan"] + r[3:], "non-finite"),
    (lambda r: r[:3] + ["0,inf,0,0,1000"] + r[3:], "non-finite"),
    (lambda r: r[:3] + ["0,1.25,0,0,-5"] + r[3:], "non-positive"),
    (lambda r: r[:3] + ["0,1.25,0,0,0"] + r[3:], "non-positive"),
    (lambda r: r[:3] + ["0,1.25,9,0,1000"] + r[3:], "unknown module or sensor"),
    (lambda r: r[:3] + ["0,1.25,0,6,1000"] + r[3:], "unknown module or sensor"),
    (lambda r: r + ["1,9.5,0,0,1000"], "duplicate"),
    (lambda r: r + ["1,2.0,0,0,1000"], "unsorted"),
    (lambda r: [x for x in r if not x.startswith("1,")], "expected at least 2"),
    (lambda r: r[:3] + ["0,1.25,0,0"] + r[3:], "wrong number of fields"),
    (lambda r: [x for x in r if not (x.startswith("1,") and x.endswith(
        tuple(f",0,1,{1010 + t}" for t in np.arange(0, 10, 0.5))))], "same sensors"),
])
def test_bad_logs_are_refused_naming_the_rows(edit, words):
    with pytest.raises(InputError) as e:
        parse_logs(_text(edit(_good())), 7, source="x.csv")
    msg = str(e.value)
    assert words in msg and "\n" not in msg and msg.startswith("x.csv")


def test_error_lists_first_few_rows_and_a_count():
    rows = _good()
    rows = rows[:1] + [r.rsplit(",", 1)[0] + ",-1" for r in rows[1:9]] + rows[9:]
    with pytest.raises(InputError) as e:
        parse_logs(_text(rows), 7)
    msg = str(e.value)
    assert "8 row(s) with non-positive" in msg and "line 2 " in msg and "and 3 more" in msg


def test_cli_bad_data_exit_2_nothing_written(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text(_text(_good()[:1] + ["0,0.0,0,0,-1"]))
    out = tmp_path / "out"
    rc = cli_main(["diagnose", "--data", str(bad), "--out", str(out)])
    assert rc == 2 and not out.exists()
    err = capsys.readouterr().err
    assert err.startswith("foamsim: error:") and err.count("\n") == 1
    assert [p.name for p in tmp_path.iterdir()] == ["bad.csv"]


def test_cli_surrogate_bad_options_exit_2(tmp_path, capsys):
    out = tmp_path / "d.csv"
    for argv in (["--effects", "leak,wobble"], ["--noise", "-1"], ["--trials", "1"],
                 ["--ar-rho", "1.0"], ["--set", "leak.nope=1"]):
        rc = cli_main(["surrogate", "--out", str(out), *argv])
        assert rc == 2, argv
        assert not out.exists()
    assert "error" in capsys.readouterr().err
