"""Does a 2 % change in Eq. (1) fail the pinned headline tests?

Applies each mutation below to a copy of spring_model/sensors.py in a scratch tree, runs
tests/spring_model/test_headline_numbers.py against it, and prints which mutations the tests
catch. Exit status 1 if any mutation survives.

    .venv/bin/python scripts/mutation_check.py
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TEST = "test_headline_numbers.py"
# (name, text in sensors.py, replacement): each scales one part of Eq. (1) by 1.02.
MUTATIONS = [
    ("stretch x1.02", "return ccw[..., None] * u + cw[..., None] * v",
     "return 1.02 * (ccw[..., None] * u + cw[..., None] * v)"),
    ("vector compression x1.02",
     "return A * np.linalg.norm(t.f_int + t.f_beta, axis=-1) * t.attached",
     "return 1.02 * A * np.linalg.norm(t.f_int + t.f_beta, axis=-1) * t.attached"),
    ("squeeze x1.02", "return A * np.maximum(t.squeeze, 0.0)",
     "return 1.02 * A * np.maximum(t.squeeze, 0.0)"),
    ("magnitude compression x1.02",
     "return A * (np.linalg.norm(t.f_int, axis=-1) + np.linalg.norm(t.f_beta, axis=-1))",
     "return 1.02 * A * (np.linalg.norm(t.f_int, axis=-1) + np.linalg.norm(t.f_beta, axis=-1))"),
    ("linear sigma, middle edge 1/2 -> 0.51", '"linear": np.array([5 / 6, 1 / 2, 1 / 6])',
     '"linear": np.array([5 / 6, 0.51, 1 / 6])'),
    ("own internal force x1.02 (vector reading)", "f_int = f[network.internal][..., None] * lhat",
     "f_int = 1.02 * f[network.internal][..., None] * lhat"),
]


def main() -> int:
    src = (ROOT / "spring_model" / "sensors.py").read_text()
    survived = []
    for name, old, new in [("baseline (no mutation)", "", "")] + MUTATIONS:
        if old and src.count(old) != 1:
            print(f"{name}: pattern not found once in sensors.py (update this script)")
            return 2
        with tempfile.TemporaryDirectory() as tmp:
            shutil.copytree(ROOT / "spring_model", Path(tmp) / "spring_model")
            (Path(tmp) / "spring_model" / "sensors.py").write_text(src.replace(old, new))
            # the tests' conftest puts its own root first on sys.path: copy it with the test
            (Path(tmp) / "tests" / "spring_model").mkdir(parents=True)
            shutil.copy(ROOT / "tests" / "conftest.py", Path(tmp) / "tests")
            shutil.copy(ROOT / "tests" / "spring_model" / TEST, Path(tmp) / "tests" / "spring_model")
            env = dict(os.environ, PYTHONPATH=tmp)
            where = subprocess.run([sys.executable, "-c", "import spring_model.sensors as s; "
                                    "print(s.__file__)"], cwd=tmp, env=env, text=True,
                                   capture_output=True).stdout.strip()
            if not where.startswith(tmp):
                print(f"{name}: the scratch copy was not imported ({where!r})")
                return 2
            r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider",
                                str(Path(tmp) / "tests" / "spring_model" / TEST)],
                               cwd=tmp, env=env, capture_output=True, text=True)
        caught = r.returncode != 0
        if not old:
            if caught:
                print(f"baseline fails: the pinned tests must pass unmutated\n{r.stdout[-2000:]}")
                return 2
            print("baseline (no mutation): passes", flush=True)
            continue
        print(f"{name}: {'caught' if caught else 'SURVIVED'}", flush=True)
        if not caught:
            survived.append(name)
    print(f"{len(MUTATIONS) - len(survived)} of {len(MUTATIONS)} mutations caught")
    return 1 if survived else 0


if __name__ == "__main__":
    sys.exit(main())
