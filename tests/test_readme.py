"""README.md as a newcomer reads it: its Python blocks run as written, its test command is
the one CI runs, its command table lists every `foamsim` subcommand (its length: tests/test_docs.py)."""
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"


def readme() -> str:
    return README.read_text(encoding="utf-8")


def python_blocks(text: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```$", text, flags=re.S | re.M)


def test_readme_python_blocks_run(tmp_path):
    """The three blocks (spring model, FEM, bound) in one interpreter, in order, from the
    repository root, as a reader pasting them would; their own asserts check the physics."""
    blocks = python_blocks(readme())
    assert len(blocks) == 3, f"expected 3 python blocks in README.md, found {len(blocks)}"
    assert "solve_equilibrium" in blocks[0] and "sensor_readings" in blocks[0]
    assert "run_configuration" in blocks[1]
    assert "compare.json" in blocks[2]
    pytest.importorskip("dolfinx")
    script = tmp_path / "readme_blocks.py"
    script.write_text("\n".join(blocks), encoding="utf-8")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, str(script)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = proc.stdout
    assert "in regime: True" in out
    # the bound block prints the committed maxima; the README's headline table quotes them
    assert "squeeze_force 4.863" in out and "stretch_force 16.015" in out, out


def test_readme_spring_block_alone():
    """The spring-model block needs numpy and scipy only and runs in-process."""
    ns: dict = {}
    exec(compile(python_blocks(readme())[0], "README.md[python 1]", "exec"), ns)
    r = ns["readings"]
    assert r.output.shape == (7, 6)
    # Eq. (1): a module's strain is the mean of its six outputs
    assert r.module_strain == pytest.approx(r.output.mean(axis=1))


def test_readme_test_command_is_cis():
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    assert "bash scripts/test.sh" in ci
    text = readme()
    assert "bash scripts/test.sh" in text and "bash scripts/setup.sh" in text


def test_readme_lists_every_subcommand():
    from foamsim.cli import subcommands
    names = set(subcommands())
    assert len(names) >= 10
    listed = set(re.findall(r"^\| `foamsim ([a-z-]+)` \|", readme(), flags=re.M))
    assert listed == names, (f"README command table: missing {sorted(names - listed)}, "
                             f"not a command {sorted(listed - names)}")


def test_readme_links_exist():
    for doc in re.findall(r"\b(docs/[a-z_]+\.md|CHANGELOG\.md|LICENSE)\b", readme()):
        assert (ROOT / doc).is_file(), f"README.md links {doc}, which does not exist"
