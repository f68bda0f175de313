"""The mutation check's table (scripts/mutation_check.py) matches the code: each mutant's
text occurs exactly once in its file and each named test exists, so that a refactor that
moves a mutated line fails here, in pytest, and not only in the mutation stage of CI."""
import importlib.util
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("mutation_check",
                                               ROOT / "scripts" / "mutation_check.py")
mutation_check = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = mutation_check      # its dataclasses look their module up
_spec.loader.exec_module(mutation_check)


@pytest.mark.parametrize("m", mutation_check.MUTANTS, ids=lambda m: m.name)
def test_each_mutant_text_occurs_once_and_its_tests_exist(m):
    text = (ROOT / m.path).read_text()
    assert text.count(m.old) == 1, f"{m.path}: {m.old!r} occurs {text.count(m.old)} times"
    assert m.new != m.old
    for node in m.tests:
        path, _, name = node.partition("::")
        src = (ROOT / path).read_text()
        assert name == "" or re.search(rf"^def {re.escape(name)}\(", src, re.M), node
