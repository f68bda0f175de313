"""Mesh tests need gmsh and meshio: import them here so a missing package fails loudly."""
import os
import tempfile
from pathlib import Path

import gmsh  # noqa: F401  (python3-gmsh; required, never skipped)
import meshio  # noqa: F401

os.environ.setdefault("FOAMSIM_MESH_CACHE", str(Path(tempfile.gettempdir()) / "foamsim-test-meshes"))
