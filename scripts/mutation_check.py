"""Mutation check: does each small plausible bug below fail a test, and the test named for it?

Each mutant is one text edit of one source file. The script copies the repository's files
(git's tracked and untracked-but-not-ignored ones) into a scratch tree once, runs every
named test there unmutated (they must pass), then for each mutant writes the edited file,
runs that mutant's tests (``pytest -x``) and restores the file. A mutant is caught when
pytest reports failing tests (exit status 1); any other status (a collection error, no test
selected) is an error of this script's table, not a catch.

    .venv/bin/python scripts/mutation_check.py            # every mutant
    .venv/bin/python scripts/mutation_check.py --quick    # the subset CI runs
    .venv/bin/python scripts/mutation_check.py --list

Exit status: 0 all caught, 1 some survived, 2 the table or the scratch tree is wrong.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
HEADLINE = "tests/spring_model/test_headline_numbers.py"


@dataclass(frozen=True)
class Mutant:
    name: str
    path: str          # the source file, relative to the repository root
    old: str           # text that occurs exactly once in it
    new: str
    tests: tuple       # pytest node ids, relative to the root
    quick: bool = True  # in the --quick subset


def _t(file: str, *names: str) -> tuple:
    return tuple(f"{file}::{n}" for n in names) if names else (file,)


SENSORS = "spring_model/sensors.py"
CONSENSUS = "spring_model/consensus.py"
MUTANTS = (
    # Eq. (1) scaled by 1.02 part by part: the pinned per-sensor headline numbers catch them
    Mutant("stretch x1.02", SENSORS, "return ccw[..., None] * u + cw[..., None] * v",
           "return 1.02 * (ccw[..., None] * u + cw[..., None] * v)", _t(HEADLINE), False),
    Mutant("vector compression x1.02", SENSORS,
           "return A * np.linalg.norm(t.f_int + t.f_beta, axis=-1) * t.attached",
           "return 1.02 * A * np.linalg.norm(t.f_int + t.f_beta, axis=-1) * t.attached",
           _t(HEADLINE), False),
    Mutant("squeeze x1.02", SENSORS, "return A * np.maximum(t.squeeze, 0.0)",
           "return 1.02 * A * np.maximum(t.squeeze, 0.0)", _t(HEADLINE), False),
    Mutant("magnitude compression x1.02", SENSORS,
           "return A * (np.linalg.norm(t.f_int, axis=-1) + np.linalg.norm(t.f_beta, axis=-1))",
           "return 1.02 * A * (np.linalg.norm(t.f_int, axis=-1) + "
           "np.linalg.norm(t.f_beta, axis=-1))", _t(HEADLINE), False),
    Mutant("linear sigma, middle edge 1/2 -> 0.51", SENSORS,
           '"linear": np.array([5 / 6, 1 / 2, 1 / 6])', '"linear": np.array([5 / 6, 0.51, 1 / 6])',
           _t(HEADLINE), False),
    Mutant("own internal force x1.02 (vector reading)", SENSORS,
           "return f[network.internal][..., None] * lhat",
           "return 1.02 * f[network.internal][..., None] * lhat", _t(HEADLINE), False),
    # each with a direct test from a hand derivation
    Mutant("Eq. (1) CW edges j..j-2 instead of j-1..j-3", SENSORS,
           "_ahead(edge_tension, -1 - d) for d in range(3)",
           "_ahead(edge_tension, -d) for d in range(3)",
           _t("tests/spring_model/test_sensors.py",
              "test_stretch_term_sums_the_ccw_and_cw_halves_edge_by_edge")),
    Mutant("Eq. (1) CCW edges j+1..j+3 instead of j..j+2", SENSORS,
           "_ahead(edge_tension, d) for d in range(3)",
           "_ahead(edge_tension, d + 1) for d in range(3)",
           _t("tests/spring_model/test_sensors.py",
              "test_stretch_term_sums_the_ccw_and_cw_halves_edge_by_edge")),
    Mutant("Eq. (3) degree 6 everywhere", CONSENSUS,
           "return (nb >= 0).sum(axis=1) * (eps_star - eps)", "return 6 * (eps_star - eps)",
           _t("tests/spring_model/test_consensus.py",
              "test_eq2_and_eq3_feedback_by_hand_with_two_and_three_neighbours")),
    Mutant("claims: faster at equal iterations", CONSENSUS,
           "value=a is not None and (b is None or a < b)",
           "value=a is not None and (b is None or a <= b)",
           _t("tests/spring_model/test_consensus.py",
              "test_claims_by_hand_on_constructed_summaries")),
    Mutant("claims: straightens = bend or consensus", CONSENSUS,
           "StraightensClaim(value=bend.value and", "StraightensClaim(value=bend.value or",
           _t("tests/spring_model/test_consensus.py",
              "test_claims_by_hand_on_constructed_summaries")),
    Mutant("FEM stretch: edge j from arcs j-1 and j", "comparisons/bound/quantities.py",
           "0.5 * (hoop + np.roll(hoop, -1, axis=1))", "0.5 * (hoop + np.roll(hoop, 1, axis=1))",
           _t("tests/comparisons/test_bound.py",
              "test_fem_stretch_takes_edge_j_from_arcs_j_and_j_plus_1")),
    Mutant("Lame lambda: 2 mu nu / (1 - nu)", "fem_reference/material.py",
           "return 2 * self.mu * self.nu / (1 - 2 * self.nu)",
           "return 2 * self.mu * self.nu / (1 - self.nu)",
           _t("tests/fem_reference/test_fem_closed_forms.py",
              "test_lame_first_parameter_by_hand")),
    Mutant("FEM overlap: sleeve depth measured inside", "fem_reference/results.py",
           "outside=True).max()", ").max()",
           _t("tests/fem_reference/test_fem_symmetry.py", "test_overlap_depths_by_hand")),
    Mutant("diagnosis: improves every fold -> any fold", "comparisons/diagnose/selection.py",
           '"improves_every_fold": bool((red > 0).all())',
           '"improves_every_fold": bool((red > 0).any())',
           _t("tests/comparisons/test_diagnose.py",
              "test_effect_in_two_of_three_trials_improves_two_folds_and_is_not_accepted")),
    # the pneumatic model's physics, each on its hand derivation
    Mutant("pneumatic air: membrane term 3 R T -> 2 R T", "spring_model/params.py",
           "+ 3.0 * R * T", "+ 2.0 * R * T",
           _t("tests/spring_model/test_pneumatic.py",
              "test_free_module_radius_and_pressure_from_the_force_balance")),
    Mutant("pneumatic core: contact block sign on (C, P_j)", "spring_model/physics.py",
           "T[j, u, v, 6, u, j, v] -= 1", "T[j, u, v, 6, u, j, v] += 1",
           _t("tests/spring_model/test_pneumatic.py",
              "test_gradient_and_hessian_match_finite_differences_with_core_contacts")),
    Mutant("pneumatic squeeze: neighbours' air left out", SENSORS,
           "        total = total + _node_sum(network.perimeter.ravel(), interior.reshape(-1, 2), "
           "len(x))",
           "        total = total",
           _t("tests/spring_model/test_pneumatic.py", "test_newtons_third_law_at_the_contacts")),
    Mutant("Newton: stops at max|g| <= 10 gtol", "spring_model/newton.py",
           "if gnorm <= gtol and not polish:", "if gnorm <= 10 * gtol and not polish:",
           _t("tests/spring_model/test_newton.py",
              "test_minimise_returns_only_below_gtol_measured_independently")),
)


SKIP_ANY = {".git", ".venv", "__pycache__", ".pytest_cache", ".ruff_cache"}
SKIP_TOP = {"results", "build", "cache", ".foamsim-cache"}     # .gitignore's top-level dirs


def _repo_files() -> list:
    """git's tracked and untracked-not-ignored files; outside a git checkout every file but
    those in .gitignore's directories."""
    try:
        out = subprocess.run(["git", "ls-files", "-z", "--cached", "--others",
                              "--exclude-standard"], cwd=ROOT, capture_output=True,
                             check=True).stdout
        return [p for p in out.decode().split("\0") if p and (ROOT / p).is_file()]
    except (OSError, subprocess.CalledProcessError):
        return [str(p.relative_to(ROOT)) for p in ROOT.rglob("*") if p.is_file()
                and not SKIP_ANY.intersection(p.relative_to(ROOT).parts)
                and p.relative_to(ROOT).parts[0] not in SKIP_TOP
                and not p.parent.name.endswith(".egg-info")]


def _pytest(tmp: Path, tests, env) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider",
                           *tests], cwd=tmp, env=env, capture_output=True, text=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="only the mutants marked quick")
    ap.add_argument("--list", action="store_true", help="print the mutants and exit")
    a = ap.parse_args(argv)
    mutants = [m for m in MUTANTS if m.quick or not a.quick]
    if a.list:
        for m in mutants:
            print(f"{m.name}  [{m.path}]  {' '.join(m.tests)}")
        return 0
    for m in mutants:
        n = (ROOT / m.path).read_text().count(m.old)
        if n != 1:
            print(f"{m.name}: its text occurs {n} times in {m.path}, expected once "
                  "(update scripts/mutation_check.py)")
            return 2
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="foamsim-mutation-") as tmp:
        tmp = Path(tmp)
        for p in _repo_files():
            (tmp / p).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / p, tmp / p)
        # no .pyc: a mutant of the same size written in the same second would reuse it
        env = dict(os.environ, PYTHONPATH=str(tmp), PYTHONDONTWRITEBYTECODE="1")
        pkgs = sorted({m.path.split("/")[0] for m in mutants})
        code = ("import importlib, sys; print(' '.join(importlib.import_module(p).__file__ "
                "for p in sys.argv[1:]))")
        where = subprocess.run([sys.executable, "-c", code, *pkgs], cwd=tmp, env=env,
                               text=True, capture_output=True).stdout.split()
        if len(where) != len(pkgs) or not all(w.startswith(str(tmp)) for w in where):
            print(f"the scratch copy was not imported ({where!r})")
            return 2
        tests = sorted({t for m in mutants for t in m.tests})
        r = _pytest(tmp, tests, env)
        if r.returncode != 0:
            print(f"baseline fails: the named tests must pass unmutated\n{r.stdout[-3000:]}")
            return 2
        print(f"baseline (no mutant): {len(tests)} test ids pass "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)
        survived, broken = [], []
        for m in mutants:
            src = (tmp / m.path).read_text()
            t1 = time.perf_counter()
            (tmp / m.path).write_text(src.replace(m.old, m.new))
            try:
                r = _pytest(tmp, m.tests, env)
            finally:
                (tmp / m.path).write_text(src)
            verdict = {0: "SURVIVED", 1: "caught"}.get(r.returncode,
                                                       f"ERROR (pytest exit {r.returncode})")
            print(f"{m.name}: {verdict} ({time.perf_counter() - t1:.1f} s)", flush=True)
            if r.returncode == 0:
                survived.append(m.name)
            elif r.returncode != 1:
                broken.append(m.name)
                print(r.stdout[-2000:] + r.stderr[-2000:])
    print(f"{len(mutants) - len(survived) - len(broken)} of {len(mutants)} mutants caught "
          f"({time.perf_counter() - t0:.0f} s)")
    return 2 if broken else 1 if survived else 0


if __name__ == "__main__":
    sys.exit(main())
