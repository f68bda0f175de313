"""Docs and code describe the product as it is: no tracker references ("issue 14"), no
"session" or "helper" history words, no dates outside the dated tables of
docs/performance.md and the CHANGELOG, and a README of at most 200 lines."""
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README_MAX_LINES = 200

# History words. "helper" is flagged as a word on its own; product names that contain it
# (none today) would be listed in ALLOWED with the reason.
HISTORY = {
    "session": re.compile(r"\bsessions?\b", re.I),
    "issue N": re.compile(r"\bissues?[ -]?#?\d+", re.I),
    "the issue": re.compile(r"\bthe issue(?:'s)?\b", re.I),
    "helper": re.compile(r"\bhelpers?\b", re.I),
}
DATE = re.compile(r"\b20\d\d-\d\d-\d\d\b")
ALLOWED: dict[str, set[str]] = {}     # {relative path: {pattern name}} exempted, with a reason
PACKAGES = ("spring_model", "meshes", "fem_reference", "comparisons", "foamsim", "scripts")
# Dated measurements live in docs/performance.md's tables; history in CHANGELOG.md.
DOCS_EXEMPT = {"performance.md"}


def product_docs() -> list[Path]:
    docs = [p for p in sorted((ROOT / "docs").glob("*.md")) if p.name not in DOCS_EXEMPT]
    return [ROOT / "README.md", *docs]


def product_code() -> list[Path]:
    files = []
    for pkg in PACKAGES:
        files += sorted((ROOT / pkg).rglob("*.py"))
        files += sorted((ROOT / pkg).rglob("*.toml"))
    return files + [ROOT / ".ci" / "run", *sorted((ROOT / "scripts").glob("*.sh"))]


def findings(path: Path, text: str, *, dates: bool) -> list[str]:
    rel = str(path.relative_to(ROOT)) if path.is_absolute() else str(path)
    out = []
    patterns = dict(HISTORY, **({"date": DATE} if dates else {}))
    for n, line in enumerate(text.splitlines(), 1):
        for name, rx in patterns.items():
            if name in ALLOWED.get(rel, set()):
                continue
            m = rx.search(line)
            if m:
                out.append(f"{rel}:{n}: {name} {m.group(0)!r}: {line.strip()[:100]}")
    return out


def test_scanner_flags_history():
    """The patterns catch what they are for and leave product words alone."""
    bad = ("written in a later session", "see issue 14 item 4", "Issue 11, item 3",
           "the issue-6 benchmark", "as the issue pairs them", "a helper wrote it",
           "measured 2026-12-17 on this machine")
    for line in bad:
        assert findings(Path("x.md"), line, dates=True), line
    good = ("Eq. (1)'s stretch term", "seed 20261216", "issued by the solver",
            "a tissue-like membrane", "sensor 4 is not recorded", "the 2 C x 2 C system")
    for line in good:
        assert not findings(Path("x.md"), line, dates=True), line


def test_scan_sees_the_files():
    docs, code = product_docs(), product_code()
    assert len(docs) >= 6 and all(p.is_file() for p in docs)
    assert len(code) >= 100, len(code)
    assert ROOT / "docs" / "performance.md" not in docs


def test_docs_have_no_history_words_or_dates():
    bad = [f for p in product_docs() for f in findings(p, p.read_text(encoding="utf-8"), dates=True)]
    assert not bad, "history in docs (dated figures go to docs/performance.md tables, " \
                    "history to CHANGELOG.md):\n" + "\n".join(bad)


def test_code_has_no_history_words_or_dates():
    bad = [f for p in product_code() for f in findings(p, p.read_text(encoding="utf-8"), dates=True)]
    assert not bad, "history in code comments or docstrings:\n" + "\n".join(bad)


def test_readme_is_short():
    n = len((ROOT / "README.md").read_text(encoding="utf-8").splitlines())
    assert n <= README_MAX_LINES, f"README.md has {n} lines; keep it <= {README_MAX_LINES}"
