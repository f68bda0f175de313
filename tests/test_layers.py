"""The package layers (docs/install.md, Package layout): the library packages never import the application
package ``foamsim``, never print, parse arguments, plot or render; no private name is used
across packages; ``spring_model`` imports with numpy and scipy alone."""
import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LIBRARY = ("spring_model", "meshes", "fem_reference", "comparisons")
APP_ONLY = {"foamsim", "argparse", "matplotlib", "pyvista", "vtk"}

# Known exceptions, each with its reason; the test fails on any other.
TRANSITIONAL = set()
PRIVATE_ACROSS = set()
# the FEM worker processes' entry points (one-line error for the parent task, argv)
JOBS = {"comparisons/bound/fem_job.py", "comparisons/bound/uncertainty_job.py"}
PRINTS = set(JOBS)
ARGV = set(JOBS)


def _modules():
    for pkg in LIBRARY:
        for p in sorted((ROOT / pkg).rglob("*.py")):
            rel = str(p.relative_to(ROOT))
            yield rel, pkg, ast.parse(p.read_text(), rel)


def _imports(tree):
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, None
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            for a in node.names:
                yield node.module, a.name


def test_library_never_imports_the_application_layer_or_display_code():
    bad = []
    for rel, pkg, tree in _modules():
        for mod, _ in _imports(tree):
            top = mod.split(".")[0]
            if top in APP_ONLY and (rel, top) not in TRANSITIONAL:
                bad.append(f"{rel}: imports {mod}")
    assert not bad, bad


def test_no_private_name_is_used_across_packages():
    bad = []
    for rel, pkg, tree in _modules():
        for mod, name in _imports(tree):
            top = mod.split(".")[0]
            if top in LIBRARY + ("foamsim",) and top != pkg and name and name.startswith("_") \
                    and (rel, mod, name) not in PRIVATE_ACROSS:
                bad.append(f"{rel}: from {mod} import {name}")
    for p in sorted((ROOT / "foamsim").glob("*.py")):
        for mod, name in _imports(ast.parse(p.read_text())):
            if mod.split(".")[0] in LIBRARY and name and name.startswith("_"):
                bad.append(f"foamsim/{p.name}: from {mod} import {name}")
    assert not bad, bad


def test_library_never_prints_or_reads_argv():
    bad = []
    for rel, pkg, tree in _modules():
        for node in ast.walk(tree):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
                    and node.func.id == "print" and rel not in PRINTS):
                bad.append(f"{rel}:{node.lineno}: print()")
            if (isinstance(node, ast.Attribute) and node.attr in ("stdout", "stderr", "argv")
                    and isinstance(node.value, ast.Name) and node.value.id == "sys"
                    and rel not in PRINTS | ARGV):
                bad.append(f"{rel}:{node.lineno}: sys.{node.attr}")
    assert not bad, bad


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
    """Module -> the modules of ``pkg`` it imports (at any depth of its code, lazy imports
    inside functions included)."""
    graph = {}
    for p in sorted((ROOT / pkg).glob("*.py")):
        name = p.stem
        deps = set()
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.ImportFrom):
                if node.level == 1 and node.module:
                    deps.add(node.module.split(".")[0])
                elif node.level == 1:
                    deps.update(a.name for a in node.names)
                elif node.level == 0 and node.module and node.module.startswith(pkg + "."):
                    deps.add(node.module.split(".")[1])
            elif isinstance(node, ast.Import):
                deps.update(a.name.split(".")[1] for a in node.names
                            if a.name.startswith(pkg + "."))
        graph[name] = deps - {name, "__init__"}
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


def test_spring_model_modules_import_without_a_cycle():
    c = _cycle(_package_graph("spring_model"))
    assert c is None, " -> ".join(c)
