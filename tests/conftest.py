"""Shared test set-up. A required package that is missing fails the run loudly (no silent
skips)."""
import importlib.metadata
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

# pyvista/VTK before any test loads dolfinx or PETSc (dolfinx 0.5.2 loads its libraries with
# RTLD_GLOBAL; a VTK loaded after them aborts the process on its first render). Here, not
# only in tests/fem_reference, so that every subset of the suite has the full run's order
# (`pytest tests/foamsim` alone aborted in a render test).
os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
import pyvista  # noqa: E402

pyvista.OFF_SCREEN = True


def pytest_report_header(config):
    """The release and the FEM stack under test, so a log shows which compat branch ran
    (read from package metadata: importing dolfinx here would precede VTK, see
    tests/fem_reference/conftest.py)."""
    def ver(name):
        try:
            return importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            return "absent"
    try:
        debian = open("/etc/debian_version").read().strip()
    except OSError:
        debian = "unknown"
    return (f"foamsim: Debian {debian}, dolfinx {ver('fenics-dolfinx')}, "
            f"ufl {ver('fenics-ufl')}, petsc4py {ver('petsc4py')}, numpy {ver('numpy')}, "
            f"scikit-sparse {ver('scikit-sparse')}")
