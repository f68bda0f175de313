"""Headless PNG of the maximum principal strain on the deformed mesh (a thin pyvista adapter).

Imports pyvista (and so VTK) at import time: import this module BEFORE dolfinx in any
process that renders (dolfinx 0.5.2 loads its libraries with RTLD_GLOBAL and a VTK loaded
after it aborts on the first render with a scalar bar).
"""
from __future__ import annotations

import os

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
import pyvista  # noqa: E402

pyvista.OFF_SCREEN = True


def render_strain_png(points, triangles, values, path, title="max principal strain"):
    """points (N, 2) deformed [mm], triangles (T, 3) int, values (T,) per cell -> PNG file."""
    import numpy as np
    pts = np.column_stack([points, np.zeros(len(points))])
    faces = np.column_stack([np.full(len(triangles), 3), triangles]).ravel()
    grid = pyvista.PolyData(pts, faces)
    grid.cell_data[title] = np.asarray(values, dtype=float)
    pl = pyvista.Plotter(off_screen=True, window_size=(1200, 1000))
    pl.add_mesh(grid, scalars=title, cmap="viridis", show_edges=False,
                scalar_bar_args={"title": title})
    pl.view_xy()
    pl.screenshot(str(path))
    pl.close()
