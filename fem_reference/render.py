"""Transitional: rendering moved to ``foamsim.render`` (application code). This module only
loads pyvista/VTK, for ``tests/fem_reference/conftest.py``, which imports it to load VTK
before dolfinx (dolfinx 0.5.2 loads its libraries with RTLD_GLOBAL; a VTK loaded after it
aborts on the first render with a scalar bar). Remove it once that conftest imports pyvista
directly; no library module imports it."""
import os

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
import pyvista  # noqa: E402,F401

pyvista.OFF_SCREEN = True
