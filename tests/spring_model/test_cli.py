"""The foamsim command line: outputs, and bad input refused with status 2 and no file."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from foamsim import cli as foamsim_cli

ROOT = Path(__file__).resolve().parents[2]


def run(args):
    return foamsim_cli.main(args)


def test_solve_writes_the_documented_json(tmp_path):
    out = tmp_path / "r.json"
    assert run(["solve", "--layout", "sheet:4x3", "--setpoints", "bent", "--out", str(out)]) == 0
    r = json.loads(out.read_text())
    for key in ("energy", "converged", "in_regime", "iterations", "seconds", "gradient_norm",
                "saddle_escapes", "modules"):
        assert key in r
    assert r["saddle_escapes"] == 0          # the bent sheet's lattice start is no saddle
    m = r["modules"][5]
    assert m["id"] == 5 and m["row"] == 1 and m["level"] == pytest.approx(2 / 3)
    assert len(m["center"]) == 2 and m["radius"] > 27
    assert [s["index"] for s in m["sensors"]] == list(range(6))
    assert {"output", "membrane_strain"} <= set(m["sensors"][0])


def test_solve_trf_and_sleeve(tmp_path):
    out = tmp_path / "r.json"
    assert run(["solve", "--layout", "hex7", "--sleeve", "--solver", "trf", "--setpoints",
                "0.3", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["solver"] == "trf"


def test_simulate_writes_csv_and_npz(tmp_path):
    sched = tmp_path / "s.csv"
    sched.write_text("time_s,module,target_level\n0.0,1,0.6\n")
    out = tmp_path / "sim"
    assert run(["simulate", "--layout", "hex7", "--sleeve", "--initial", "0.5", "--schedule",
                str(sched), "--duration", "1", "--out", str(out)]) == 0
    assert (out / "sensor_log.csv").read_text().startswith("trial,time_s,module,sensor,value\n")
    assert (out / "sensor_log.npz").exists()


BAD_TOML = {
    "missing key": ("[module]\nr_min = 27.0\n", "missing key"),
    "negative stiffness": (None, "expected a positive number"),
    "malformed": ("[module\n", "malformed TOML"),
    "nan": (None, "finite"),
    "unknown key": (None, "unknown key"),
}


def _toml_with(replace_from, replace_to):
    from spring_model.params import default_params_text
    return default_params_text().replace(replace_from, replace_to)


@pytest.mark.parametrize("args, msg", [
    (["--layout", "octagon"], "layout 'octagon'"),
    (["--setpoints", "1.2"], "expected a level in [0, 1]"),
    (["--setpoints", "nan"], "expected a level in [0, 1]"),
    (["--params", "PARAMS:[module\n"], "malformed TOML"),
    (["--params", "PARAMS:[module]\nr_min = 27.0\n"], "missing"),
    (["--params", "PARAMS:k_membrane = 1.0:k_membrane = -1.0"], "k_membrane = -1.0: expected a positive"),
    (["--params", "PARAMS:A = 1.3:A = nan"], "expected a finite number"),
    (["--params", "PARAMS:dt = 0.1:dtt = 0.1"], "unknown key"),
    (["--params", "PARAMS:weighting = \"linear\":weighting = \"cubic\""], "expected one of"),
])
def test_bad_input_is_refused(tmp_path, capsys, args, msg):
    args = list(args)
    if args[0] == "--params":
        spec = args[1][len("PARAMS:"):]
        f = tmp_path / "p.toml"
        if spec.count(":") == 2 and not spec.startswith("["):
            frm, to = spec.split(":")[0], spec.split(":")[1]
            f.write_text(_toml_with(frm, to))
        elif ":" in spec and not spec.startswith("["):
            frm, to = spec.split(":", 1)
            f.write_text(_toml_with(frm, to))
        else:
            f.write_text(spec)
        args[1] = str(f)
    out = tmp_path / "r.json"
    code = run(["solve", *args, "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert msg in err and err.count("\n") == 1
    assert not out.exists() and not list(tmp_path.glob(".r.json*"))


def test_overlapping_layout_file_refused(tmp_path, capsys):
    f = tmp_path / "lay.csv"
    f.write_text("x,y\n0,0\n0.3,0\n")
    out = tmp_path / "r.json"
    assert run(["solve", "--layout", str(f), "--out", str(out)]) == 2
    assert "overlapping centres" in capsys.readouterr().err
    assert not out.exists()


def test_console_script_help_for_every_subcommand():
    """The README's commands are the CLI's: every `foamsim X` it names exists, every
    subcommand is in the README, the top-level help lists each, and each has --help."""
    import re
    exe = Path(sys.executable).with_name("foamsim")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "foamsim"]
    out = subprocess.run(cmd + ["--help"], capture_output=True, text=True, check=True).stdout
    names = set(foamsim_cli.subcommands())
    readme = (ROOT / "README.md").read_text()
    documented = set(re.findall(r"(?:`|bin/)foamsim ([a-z][a-z-]*)", readme))
    assert documented, "no `foamsim <command>` found in README.md"
    assert documented <= names, f"in the README, not a command: {sorted(documented - names)}"
    assert names <= documented, f"a command the README omits: {sorted(names - documented)}"
    listed = set(re.findall(r"^    ([a-z][a-z-]*)(?:  |$)", out, flags=re.M))
    assert listed == names, out
    for s in sorted(names):
        r = subprocess.run(cmd + [s, "--help"], capture_output=True, text=True)
        assert r.returncode == 0 and r.stdout.startswith("usage: foamsim " + s), (s, r.stderr)


def test_loadcell_spring_k_rises_with_level(tmp_path, capsys):
    out = tmp_path / "lc"
    assert run(["loadcell", "--model", "spring", "--levels", "0,0.5,1", "--out", str(out)]) == 0
    rec = json.loads((out / "loadcell.json").read_text())
    k = rec["k_module"]
    assert k[0] < k[1] < k[2]                     # the Fig. 2e trend
    assert all(k_i > rec["k_membrane"] for k_i in k)   # module stiffer than its membrane
    assert (out / "loadcell.png").exists()
    assert run(["loadcell", "--levels", "0,2", "--out", str(tmp_path / "bad")]) == 2
    assert not (tmp_path / "bad").exists()


def test_presets_load_by_name_and_print(capsys):
    import tomllib

    from spring_model.params import default_params_text, load_params, preset_names, preset_text
    assert "paper" in preset_names()
    dflt = tomllib.loads(default_params_text())
    for name in preset_names():
        raw = tomllib.loads(preset_text(name))
        # the default file's tables and keys, in order; a complete, valid parameter file
        assert [(t, list(v)) for t, v in raw.items()] == [(t, list(v)) for t, v in dflt.items()]
        assert load_params(name) != load_params(None)
        assert run(["params", "--preset", name]) == 0
        assert capsys.readouterr().out == preset_text(name)
    assert run(["params", "--preset", "nosuchpreset"]) == 2
    assert "nosuchpreset" in capsys.readouterr().err
