"""Every class of bad input, for every subcommand (the list taken from the parser itself):
exit status 2, one line ``foamsim: error: ...`` naming the value, nothing written, and no
computing first (each case runs in well under a second)."""
import os
import stat
import time
from pathlib import Path

import pytest

from foamsim.cli import main, subcommands
from spring_model.params import default_params_text
from spring_model.protocol import protocol_to_toml, validation7

BAD_BYTES = b"x,y\n0,0\n\xff\xfe1,0\n"
GOOD_LAYOUT = "x,y\n0,0\n1,0\n"

# Valid arguments per subcommand, with the file-output flag (kind "file") or directory-output
# flag (kind "dir"). {tmp} is the test's directory; {...} names of files made by _inputs.
BASE = {
    "solve": (["--layout", "hex7"], "--out", "file"),
    "simulate": (["--layout", "hex7", "--schedule", "{schedule}"], "--out", "dir"),
    "demo": ([], "--out", "dir"),
    "validate": ([], "--out", "dir"),
    "consensus": (["--sheet", "6x4"], "--out", "dir"),
    "loadcell": ([], "--out", "dir"),
    "fem": (["--layout", "hex7", "--setpoints", "0.5"], "--out", "dir"),
    "diagnose": (["--data", "{data}"], "--out", "dir"),
    "surrogate": ([], "--out", "file"),
    "compare": ([], "--out", "dir"),
    "params": ([], None, None),
    "bench": (["--sizes", "1000"], "--out", "file"),
    "paper-check": (["--points", "2", "--refine", "0", "--no-consensus"], "--out", "dir"),
}
# the FEM takes no spring-model parameters (its inputs: fem_reference.material / .hardware)
WITH_PARAMS = [c for c in BASE if c not in ("params", "bench", "fem")]
WITH_PROTOCOL = ["validate", "diagnose", "surrogate"]


def _params(frm, to):
    text = default_params_text()
    assert frm in text
    return text.replace(frm, to)


def _cases():
    cases = []

    def add(cmd, cls, argv, word, files=None, out=None):
        cases.append(pytest.param(cmd, argv, word, files or {}, out, id=f"{cmd}-{cls}"))

    for cmd, (base, flag, kind) in BASE.items():
        if flag is None:
            continue
        # output locations, checked first
        if kind == "dir":
            add(cmd, "out-is-a-file", base + [flag, "{tmp}/existing.txt"], "not a directory")
            add(cmd, "out-is-a-device", base + [flag, "/dev/null"], "not a directory")
        else:
            add(cmd, "out-is-a-directory", base + [flag, "{tmp}"], "is a directory")
            add(cmd, "out-is-a-device", base + [flag, "/dev/full"], "not a regular file")
            add(cmd, "out-ends-with-slash", base + [flag, "{tmp}/new/"], "expected a file")
        add(cmd, "out-empty", base + [flag, ""], "expected a")
        add(cmd, "out-parent-missing", base + [flag, "{tmp}/no/such/x"], "does not exist")
        add(cmd, "out-unwritable", base + [flag, "/proc/foamsim-x"], "cannot write")
    for cmd in WITH_PARAMS:
        base, flag, _ = BASE[cmd]
        out = [flag, "{tmp}/o"]
        add(cmd, "params-bad-bytes", base + ["--params", "{badbytes}"] + out, "not UTF-8")
        add(cmd, "params-is-a-directory", base + ["--params", "{tmp}"] + out, "is a directory")
        add(cmd, "params-missing", base + ["--params", "{tmp}/none.toml"] + out, "not found")
        add(cmd, "params-unknown-preset", base + ["--params", "nosuchpreset"] + out,
            "not a preset")
        add(cmd, "params-k-internal-min-above-max", base + ["--params", "{kinv}"] + out,
            "k_internal_min")
        add(cmd, "params-nan", base + ["--params", "{pnan}"] + out, "finite")
    for cmd in WITH_PROTOCOL:
        base, flag, _ = BASE[cmd]
        out = [flag, "{tmp}/o"]
        add(cmd, "protocol-bad-bytes", base + ["--protocol", "{badbytes}"] + out, "not UTF-8")
        add(cmd, "protocol-duration-1e9", base + ["--protocol", "{longproto}"] + out,
            "time steps")
        add(cmd, "dt-1e-7", base + ["--params", "{tinydt}"] + out, "time steps")
    for cmd in ("solve", "simulate", "fem"):
        base, flag, _ = BASE[cmd]
        base = [a for a in base if a != "hex7" and a != "--layout"]
        out = [flag, "{tmp}/o"]
        add(cmd, "layout-bad-bytes", base + ["--layout", "{badbytes}"] + out, "not UTF-8")
        add(cmd, "layout-huge-sheet", base + ["--layout", "sheet:100000x100000"] + out,
            "modules; expected at most")
        add(cmd, "layout-centres-1e308", base + ["--layout", "{farlayout}"] + out,
            "expected |x|, |y| <=")
        add(cmd, "layout-unknown", base + ["--layout", "octagon"] + out, "octagon")
        add(cmd, "layout-empty", base + ["--layout", ""] + out, "expected a layout")
    add("fem", "fem-layout-over-limit", ["--layout", "sheet:1000x1000", "--setpoints", "0.5",
                                         "--out", "{tmp}/o"], "expected at most 64")
    add("fem", "mesh-size-nan", BASE["fem"][0] + ["--mesh-size", "nan", "--out", "{tmp}/o"],
        "finite")
    add("fem", "setpoints-bad-bytes", ["--layout", "hex7", "--setpoints", "{badbytes}",
                                       "--out", "{tmp}/o"], "not UTF-8")
    add("solve", "setpoints-bad-bytes", ["--setpoints", "{badbytes}", "--out", "{tmp}/o"],
        "not UTF-8")
    add("solve", "setpoints-level-nan", ["--setpoints", "nan", "--out", "{tmp}/o"],
        "expected a level")
    sim = ["--layout", "hex7", "--out", "{tmp}/o"]
    add("simulate", "schedule-bad-bytes", sim + ["--schedule", "{badbytes}"], "not UTF-8")
    add("simulate", "schedule-duplicate", sim + ["--schedule", "{dupsched}"], "two commands")
    add("simulate", "schedule-time-1e9", sim + ["--schedule", "{latesched}"], "time steps")
    add("simulate", "duration-1e9", sim + ["--schedule", "{schedule}", "--duration", "1e9"],
        "time steps")
    add("simulate", "duration-nan", sim + ["--schedule", "{schedule}", "--duration", "nan"],
        "finite")
    add("simulate", "duration-negative", sim + ["--schedule", "{schedule}", "--duration", "-1"],
        "expected a duration")
    add("consensus", "workers-0", ["--workers", "0", "--out", "{tmp}/o"], "--workers")
    add("consensus", "scheduler-unreachable", ["--scheduler", "tcp://127.0.0.1:9", "--out",
                                               "{tmp}/o"], "no Dask scheduler reachable")
    add("consensus", "seed-negative", ["--seed", "-1", "--out", "{tmp}/o"], "seed")
    add("consensus", "sheet-too-large", ["--sheet", "100x100", "--out", "{tmp}/o"],
        "expected at most")
    add("consensus", "max-iterations-0", ["--max-iterations", "0", "--out", "{tmp}/o"],
        "iteration cap")
    add("loadcell", "max-compression-nan", ["--max-compression", "nan", "--out", "{tmp}/o"],
        "finite")
    add("loadcell", "levels-outside", ["--levels", "0,2", "--out", "{tmp}/o"], "[0, 1]")
    add("diagnose", "data-bad-bytes", ["--data", "{badbytes}", "--out", "{tmp}/o"], "not UTF-8")
    add("diagnose", "data-is-a-directory", ["--data", "{tmp}", "--out", "{tmp}/o"],
        "is a directory")
    add("diagnose", "effects-unknown", ["--data", "{data}", "--effects", "wobble",
                                        "--out", "{tmp}/o"], "wobble")
    add("diagnose", "refit-unknown", ["--data", "{data}", "--refit", "k_wobble",
                                      "--out", "{tmp}/o"], "k_wobble")
    sur = ["--out", "{tmp}/d.csv"]
    add("surrogate", "param-range-malformed", sur + ["--param-range", "0.7"], "LO,HI")
    add("surrogate", "param-range-reversed", sur + ["--param-range", "1.4,0.7"], "0 < LO <= HI")
    add("surrogate", "param-range-nan", sur + ["--param-range", "nan,1"], "0 < LO <= HI")
    add("surrogate", "clock-jitter-too-large", sur + ["--sample-dt", "0.1", "--clock-jitter",
                                                      "0.05"], "sample_dt / 6")
    add("surrogate", "sample-dt-negative", sur + ["--sample-dt", "-0.1"], "a sample step")
    add("surrogate", "rest-length-range-1", sur + ["--rest-length-range", "1"], "0 <= r < 1")
    add("surrogate", "rest-length-range-negative", sur + ["--rest-length-range", "-0.1"],
        "relative range")
    add("surrogate", "compressions-unknown", sur + ["--compressions", "vector,wobble"],
        "compressions")
    add("surrogate", "trials-100000", sur + ["--trials", "100000"], "expected at most")
    add("surrogate", "scale-factor-0", sur + ["--scale-factor", "0"], "scale factor")
    add("surrogate", "scale-factor-negative", sur + ["--scale-factor", "-1"], "scale factor")
    add("surrogate", "leak-exponent-nan", sur + ["--leak-exponent", "nan"], "finite")
    add("surrogate", "noise-inf", sur + ["--noise", "inf"], "finite")
    add("surrogate", "seed-negative", sur + ["--seed", "-3"], "seed")
    add("surrogate", "fem-base-and-draw-params", sur + ["--fem-base", "--draw-params"],
        "one base")
    add("surrogate", "fem-base-workers-0", sur + ["--fem-base", "--workers", "0"], "--workers")
    add("surrogate", "fem-base-scheduler-unreachable",
        sur + ["--fem-base", "--scheduler", "tcp://127.0.0.1:9"], "no Dask scheduler reachable")
    add("surrogate", "truth-is-out", sur + ["--truth", "{tmp}/d.csv"], "same file")
    add("surrogate", "truth-is-a-device", sur + ["--truth", "/dev/full"], "not a regular")
    add("compare", "workers-0", ["--workers", "0", "--out", "{tmp}/o"], "--workers")
    add("compare", "scheduler-unreachable", ["--scheduler", "tcp://127.0.0.1:9", "--out",
                                             "{tmp}/o"], "no Dask scheduler reachable")
    add("compare", "scheduler-not-an-address", ["--scheduler", "nonsense", "--out", "{tmp}/o"],
        "no Dask scheduler reachable")
    add("compare", "mesh-size-nan", ["--mesh-size", "nan", "--out", "{tmp}/o"], "finite")
    add("compare", "cache-is-a-file", ["--cache", "{tmp}/existing.txt", "--out", "{tmp}/o"],
        "--cache")
    add("bench", "sizes-abc", ["--sizes", "abc"], "expected comma-separated module counts")
    add("bench", "sizes-negative", ["--sizes", "-5"], "in [1, 1100000]")
    add("bench", "sizes-0", ["--sizes", "0"], "in [1, 1100000]")
    add("bench", "repeats-0", ["--repeats", "0"], "repeat count")
    add("params", "unknown-argument", ["--bogus"], "unrecognized arguments")
    add("params", "preset-unknown", ["--preset", "nosuch"], "no such preset")
    add("paper-check", "from-json-missing", ["--from-json", "{tmp}/none.json", "--out", "{tmp}/o"],
        "not found")
    add("paper-check", "from-json-not-a-record", ["--from-json", "{tmp}/existing.txt", "--out",
                                                 "{tmp}/o"], "not a paper_check.json")
    for cmd, (base, flag, _) in BASE.items():
        out = [flag, "{tmp}/o"] if flag else []
        add(cmd, "unknown-option", [*base, *out, "--no-such-option"], "unrecognized")
    return cases


def _inputs(tmp: Path) -> dict:
    (tmp / "existing.txt").write_text("keep me\n")
    f = {"tmp": str(tmp)}

    def put(name, content):
        p = tmp / name
        p.write_bytes(content if isinstance(content, bytes) else content.encode())
        f[name.split(".")[0]] = str(p)
    put("badbytes.txt", BAD_BYTES)
    put("schedule.csv", "time_s,module,target_level\n0.0,1,0.6\n")
    put("dupsched.csv", "time_s,module,target_level\n1.0,1,0.6\n1.0,1,0.2\n")
    put("latesched.csv", "time_s,module,target_level\n1e9,1,0.6\n")
    put("farlayout.csv", "x,y\n0,0\n1e308,0\n")
    put("kinv.toml", _params("k_internal_max = ", "k_internal_max = 0.001 # "))
    put("pnan.toml", _params("alpha = ", "alpha = nan # "))
    put("tinydt.toml", _params("dt = 0.1", "dt = 1e-7"))
    put("longproto.toml", protocol_to_toml(validation7()).replace("duration_s = 70.0",
                                                                  "duration_s = 1e9"))
    put("data.csv", "trial,time_s,module,sensor,resistance\n0,0.0,0,0,100\n")
    return f


def _snapshot(tmp: Path):
    return sorted((str(p.relative_to(tmp)), p.stat().st_size) for p in tmp.rglob("*"))


@pytest.mark.parametrize("cmd, argv, word, files, out", _cases())
def test_bad_input_is_refused_before_computing(tmp_path, capsys, cmd, argv, word, files, out):
    f = _inputs(tmp_path)
    argv = [a.format(**f) for a in argv]
    before = _snapshot(tmp_path)
    t0 = time.perf_counter()
    status = main([cmd, *argv])
    seconds = time.perf_counter() - t0
    err = capsys.readouterr().err
    assert status == 2, (status, err)
    assert err.startswith("foamsim: error: ") and err.count("\n") == 1, err
    assert word in err, err
    assert _snapshot(tmp_path) == before, "something was written"
    assert stat.S_ISCHR(os.stat("/dev/full").st_mode) and stat.S_ISCHR(os.stat("/dev/null").st_mode)
    assert seconds < 5, f"{seconds:.1f} s: refused only after computing?"


def test_the_table_covers_every_subcommand_of_the_parser():
    names = set(subcommands())
    assert names == set(BASE), names ^ set(BASE)
    covered = {p.values[0] for p in _cases()}
    assert covered == names
    print(f"{len(_cases())} bad-input cases over {len(names)} subcommands")
