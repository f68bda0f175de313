"""Protocol files: the built-in validation7, round trips, and bad files refused."""
import numpy as np
import pytest

from spring_model import default_params
from spring_model.errors import InputError
from spring_model.protocol import (Event, Protocol, load_protocol, protocol_to_toml,
                                   run_protocol, validation7)

P = default_params()


def roundtrip(p, tmp_path, name="p.toml"):
    f = tmp_path / name
    f.write_text(protocol_to_toml(p))
    return load_protocol(f)


def test_validation7_is_the_papers_sequence():
    p = validation7()
    lay = p.build_layout()
    assert lay.n_modules == 7 and p.sleeve and p.listener == 0
    s0 = p.levels(lay, P)
    # 3.5 s at 3.3 mm/s over r_max - r_min = 23 mm
    assert s0 == pytest.approx(np.full(7, 3.5 * 3.3 / 23))
    assert p.commands == ((34.0, 1, 1.0), (48.0, 1, 0.0)) and p.duration_s == 70.0
    assert [(e.name, e.time_s, e.window_end_s) for e in p.events] == [
        ("inflate", 34.0, 48.0), ("deflate", 48.0, 62.0)]
    assert load_protocol("validation7") == p


@pytest.mark.parametrize("proto", [
    validation7(),
    Protocol(name="sheet", layout="sheet:4x3", sleeve=False, duration_s=5.5,
             commands=((0.0, -1, 0.25), (1.3, 5, 0.9)), initial_levels="bent"),
    Protocol(name="pair \"q\"", layout=None, centres=((0.0, 0.0), (1.0, 0.0), (0.5, 0.8660254037844386)),
             rows=(0, 0, 1), sleeve=True, duration_s=2.0, initial_levels=(0.1, 0.2, 0.3),
             commands=((0.1, 2, 1.0),), listener=2, events=(Event("up", 0.1, 1.9),)),
    Protocol(name="one", layout="single", sleeve=False, duration_s=1.0, commands=(),
             initial_levels=0.4),
])
def test_round_trip(proto, tmp_path):
    back = roundtrip(proto, tmp_path)
    assert back == proto
    assert protocol_to_toml(back) == protocol_to_toml(proto)


def test_layout_csv_is_read_relative_to_the_protocol_file(tmp_path):
    (tmp_path / "lay.csv").write_text("x,y\n0,0\n1,0\n")
    p = Protocol(name="csv", layout="lay.csv", sleeve=False, duration_s=1.0,
                 commands=((0.0, 1, 0.8),), initial_levels=0.5)
    back = roundtrip(p, tmp_path)
    assert back.build_layout().n_modules == 2


def test_a_protocol_file_runs(tmp_path):
    p = Protocol(name="short", layout="hex7", sleeve=True, duration_s=1.0,
                 commands=((0.2, 1, 0.8),), initial_levels=0.5)
    net, s0, log = run_protocol(roundtrip(p, tmp_path), P)
    assert log.output.shape == (11, 7, 6) and log.levels[-1, 1] > 0.5


GOOD = '''name = "x"
layout = "hex7"
sleeve = true
initial_levels = 0.5
duration_s = 10.0

[[command]]
time_s = 1.0
module = 1
target_level = 1.0
'''

BAD = {
    "malformed": ("name = \n", "malformed TOML"),
    "unknown key": ("colour = 1\n" + GOOD, "unknown key 'colour'"),
    "unknown command key": (GOOD + "colour = 1\n", "expected exactly the keys"),
    "missing duration": (GOOD.replace("duration_s = 10.0\n", ""), "missing key 'duration_s'"),
    "two initials": (GOOD.replace("initial_levels = 0.5", "initial_levels = 0.5\n"
                                  "initial_inflation_s = 3.5"), "exactly one of"),
    "level above 1": (GOOD.replace("target_level = 1.0", "target_level = 1.5"),
                      "target_level = 1.5: expected a level in \\[0, 1\\]"),
    "negative time": (GOOD.replace("time_s = 1.0", "time_s = -2.0"), "expected a time >= 0"),
    "module out of layout": (GOOD.replace("module = 1", "module = 7"),
                             "module = 7: expected -1 \\(all\\) or 0..6"),
    "module not int": (GOOD.replace("module = 1", "module = 1.5"), "integer module id"),
    "command keys": (GOOD.replace("target_level = 1.0", "level = 1.0"), "expected exactly the keys"),
    "wrong count of levels": (GOOD.replace("initial_levels = 0.5", "initial_levels = [0.5, 0.5]"),
                              "2 levels; expected one per module \\(7\\)"),
    "bad layout": (GOOD.replace('"hex7"', '"sheet:axb"'), "sheet:CxR"),
    "missing layout file": (GOOD.replace('"hex7"', '"nope.csv"'), "not single, hex7"),
    "event window": (GOOD + '\n[[event]]\nname = "e"\ntime_s = 5.0\nwindow_end_s = 4.0\n',
                     "window_end_s = 4.0: expected > time_s = 5.0"),
    "listener": (GOOD.replace("sleeve = true", "sleeve = true\nlistener = 9"),
                 "listener = 9: expected a module id 0..6"),
    "sleeve type": (GOOD.replace("sleeve = true", 'sleeve = "yes"'), "expected true or false"),
    "nan": (GOOD.replace("duration_s = 10.0", "duration_s = nan"), "finite number"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_protocol_files_are_refused_with_one_clear_line(case, tmp_path):
    text, msg = BAD[case]
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(InputError, match=msg) as e:
        load_protocol(f)
    assert "\n" not in str(e.value) and str(f) in str(e.value)


def test_good_file_loads_and_unknown_spec_is_refused(tmp_path):
    f = tmp_path / "good.toml"
    f.write_text(GOOD)
    assert load_protocol(f).commands == ((1.0, 1, 1.0),)
    with pytest.raises(InputError, match="not a built-in protocol"):
        load_protocol(tmp_path / "missing.toml")
