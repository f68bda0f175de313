"""The package layers (docs/install.md, Package layout), one way from the top:
foamsim -> studies -> comparisons -> fem_reference -> meshes -> spring_model. A package
imports only itself and the packages below it; no package has an import cycle among its own
modules; the library packages (all below ``studies``) never print, read argv, parse arguments,
plot or render, nor does ``studies`` import the display code (its FEM worker jobs are process
entry points: they read argv and report on stderr); no private name is used across packages;
``spring_model`` imports with numpy and scipy alone."""
import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("spring_model", "meshes", "fem_reference", "comparisons", "studies", "foamsim")
LIBRARY = LAYERS[:4]
APP_ONLY = {"foamsim", "argparse", "matplotlib", "pyvista", "vtk"}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules(packages=LIBRARY):
    for pkg in packages:
        for p in sorted((ROOT / pkg).rglob("*.py")):
            rel = str(p.relative_to(ROOT))
            yield rel, pkg, ast.parse(p.read_text(), rel)


def _resolved_imports(path: Path, tree):
    """(absolute module, imported name or None) of every import in ``tree`` (relative ones
    resolved against ``path``'s package), lazy imports inside functions included."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, None
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module
            for a in node.names:
                yield mod, a.name


def _imports(tree):
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, None
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            for a in node.names:
                yield node.module, a.name


def test_library_and_studies_never_import_the_application_layer_or_display_code():
    bad = []
    for rel, pkg, tree in _modules(LIBRARY + ("studies",)):
        for mod, _ in _imports(tree):
            top = mod.split(".")[0]
            if top in APP_ONLY:
                bad.append(f"{rel}: imports {mod}")
    assert not bad, bad


def test_no_private_name_is_used_across_packages():
    bad = []
    for rel, pkg, tree in _modules(LAYERS):
        for mod, name in _imports(tree):
            top = mod.split(".")[0]
            if top in LAYERS and top != pkg and name and name.startswith("_"):
                bad.append(f"{rel}: from {mod} import {name}")
    assert not bad, bad


def test_library_never_prints_or_reads_argv():
    bad = []
    for rel, pkg, tree in _modules():
        for node in ast.walk(tree):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
                    and node.func.id == "print"):
                bad.append(f"{rel}:{node.lineno}: print()")
            if (isinstance(node, ast.Attribute) and node.attr in ("stdout", "stderr", "argv")
                    and isinstance(node.value, ast.Name) and node.value.id == "sys"):
                bad.append(f"{rel}:{node.lineno}: sys.{node.attr}")
    assert not bad, bad


def _prints_or_reads_argv(tree):
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) \
                and node.func.id == "print":
            yield node.lineno, "print()"
        if (isinstance(node, ast.Attribute) and node.attr in ("stdout", "stderr", "argv")
                and isinstance(node.value, ast.Name) and node.value.id == "sys"):
            yield node.lineno, f"sys.{node.attr}"


def _is_process_entry_point(tree) -> bool:
    """The module ends in ``if __name__ == "__main__":`` (it is run with ``python -m``)."""
    return any(isinstance(n, ast.If) and isinstance(n.test, ast.Compare)
               and isinstance(n.test.left, ast.Name) and n.test.left.id == "__name__"
               for n in tree.body)


def test_studies_print_only_in_process_entry_points():
    bad = [f"{rel}:{line}: {what}" for rel, pkg, tree in _modules(("studies",))
           if not _is_process_entry_point(tree) for line, what in _prints_or_reads_argv(tree)]
    assert not bad, bad


def test_entry_point_and_print_finders_on_constructed_modules():
    job = ast.parse("import sys\ndef main():\n    print(sys.argv)\nif __name__ == '__main__':\n"
                    "    main()\n")
    lib = ast.parse("import sys\ndef f():\n    sys.stderr.write('x')\n")
    assert _is_process_entry_point(job) and not _is_process_entry_point(lib)
    assert [w for _, w in _prints_or_reads_argv(job)] == ["print()", "sys.argv"]
    assert [w for _, w in _prints_or_reads_argv(lib)] == ["sys.stderr"]


def test_spring_model_imports_with_numpy_and_scipy_only():
    blocked = ["dolfinx", "gmsh", "pyvista", "vtk", "petsc4py", "pyamg", "mpi4py",
               "matplotlib", "meshio", "dask", "distributed", "foamsim"]
    code = f"""
import importlib.abc, pkgutil, sys
BLOCKED = {blocked!r}
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError("blocked: " + name)
sys.meta_path.insert(0, Block())
import spring_model
for m in pkgutil.iter_modules(spring_model.__path__):
    importlib.import_module("spring_model." + m.name)
loaded = sorted({{n.split(".")[0] for n in sys.modules}} & set(BLOCKED))
assert not loaded, loaded
print("ok", len(list(pkgutil.iter_modules(spring_model.__path__))))
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("ok")


def _package_graph(pkg: str) -> dict:
    """Module -> the modules of ``pkg`` (subpackages included) it imports, lazy imports inside
    functions included. ``from P import x`` with ``P.x`` a module is an import of ``P.x``."""
    files = sorted((ROOT / pkg).rglob("*.py"))
    names = {_module_name(p) for p in files}
    graph = {}
    for p in files:
        me = _module_name(p)
        deps = set()
        for mod, name in _resolved_imports(p, ast.parse(p.read_text())):
            if mod.split(".")[0] != pkg:
                continue
            deps.add(f"{mod}.{name}" if f"{mod}.{name}" in names else mod)
        graph[me] = {d for d in deps if d in names} - {me}
    return graph


def _cycle(graph: dict):
    """One import cycle as a list of modules, or None."""
    state = {}

    def visit(n, path):
        state[n] = 1
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return path[path.index(m):] + [m]
            if m not in state:
                c = visit(m, path + [m])
                if c:
                    return c
        state[n] = 2
        return None
    for n in sorted(graph):
        if n not in state:
            c = visit(n, [n])
            if c:
                return c
    return None


def test_cycle_finder_sees_a_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


def test_package_graph_resolves_relative_and_submodule_imports():
    g = _package_graph("comparisons")
    assert "comparisons.bound.configs" in g["comparisons.bound.compare"]      # from .configs
    assert "comparisons.tasks" in g["comparisons.bound.compare"]              # from ..tasks
    assert "comparisons.bound.extension" in g["comparisons.bound.compare"]    # from . import


@pytest.mark.parametrize("pkg", LAYERS)
def test_package_modules_import_without_a_cycle(pkg):
    c = _cycle(_package_graph(pkg))
    assert c is None, " -> ".join(c)


def test_packages_import_only_themselves_and_the_layers_below():
    bad = []
    for rel, pkg, tree in _modules(LAYERS):
        for mod, _ in _resolved_imports(ROOT / rel, tree):
            top = mod.split(".")[0]
            if top in LAYERS and LAYERS.index(top) > LAYERS.index(pkg):
                bad.append(f"{rel}: imports {mod} (above {pkg})")
    assert not bad, bad
