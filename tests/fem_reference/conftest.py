"""FEM tests: need dolfinx, gmsh, pyvista/VTK. Imported here so a missing package fails
loudly (collection error), never a silent skip. pyvista/VTK must be imported BEFORE dolfinx
(dolfinx 0.5.2 loads its libraries with RTLD_GLOBAL)."""
import os
import tempfile
from pathlib import Path

import fem_reference.render  # noqa: F401  (pyvista + vtk first)
import pyvista  # noqa: F401
import gmsh  # noqa: F401
import dolfinx  # noqa: F401

os.environ.setdefault("FOAMSIM_MESH_CACHE", str(Path(tempfile.gettempdir()) / "foamsim-test-meshes"))
