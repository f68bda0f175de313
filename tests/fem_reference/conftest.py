"""FEM tests: need dolfinx, gmsh, pyvista/VTK. Imported here so a missing package fails
loudly (collection error), never a silent skip. pyvista/VTK must be imported BEFORE dolfinx
(dolfinx 0.5.2 loads its libraries with RTLD_GLOBAL)."""
import os
import tempfile
from pathlib import Path

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
import pyvista  # noqa: E402  (pyvista + vtk first)
import gmsh  # noqa: E402,F401
import dolfinx  # noqa: E402,F401

pyvista.OFF_SCREEN = True

os.environ.setdefault("FOAMSIM_MESH_CACHE", str(Path(tempfile.gettempdir()) / "foamsim-test-meshes"))
