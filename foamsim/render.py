"""Headless pyvista renders (a thin adapter, application code): a spring-model collective
coloured by sensor output (like the paper's Fig. 1b and Fig. 5a) and the FEM's strain field.
pyvista is imported inside the functions only; rendering is off screen (EGL or OSMesa).

Import order (docs/fem.md, ENVIRONMENT.md): with dolfinx 0.5.2, VTK must be loaded before
dolfinx in a process that does both; ``import_vtk_first()`` does that."""
from __future__ import annotations

import os

import numpy as np


def import_vtk_first() -> None:
    """Load pyvista/VTK now (before dolfinx, which loads its libraries with RTLD_GLOBAL on
    0.5.2: a VTK loaded after it aborts on the first render with a scalar bar)."""
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista
    pyvista.OFF_SCREEN = True


def sheet_mesh_arrays(x, network, output):
    """Raw arrays of the render: every module as 6 triangles (centre, sensor j, sensor j+1)
    with its own vertex copies, so each sensor's output colours its own corner.

    Returns points (7M, 3) [mm], faces (6M, 3) vertex ids, values (7M,) (centre = module
    strain, corner j = output of sensor j), edges (6M, 2) membrane segments."""
    x = np.asarray(x, dtype=float)
    out = np.asarray(output, dtype=float)
    m = network.n_modules
    P = x[network.perimeter]                          # (M, 6, 2)
    C = x[network.centre][:, None, :]                 # (M, 1, 2)
    pts2 = np.concatenate([C, P], axis=1).reshape(-1, 2)
    points = np.column_stack([pts2, np.zeros(len(pts2))])
    base = 7 * np.arange(m)[:, None]
    j = np.arange(6)[None, :]
    faces = np.stack([np.broadcast_to(base, (m, 6)), base + 1 + j, base + 1 + (j + 1) % 6],
                     axis=-1).reshape(-1, 3)
    values = np.concatenate([out.mean(axis=1)[:, None], out], axis=1).reshape(-1)
    edges = np.stack([base + 1 + j, base + 1 + (j + 1) % 6], axis=-1).reshape(-1, 2)
    return points, faces, values, edges


def sheet_polydata(x, network, output, name="output"):
    """pyvista meshes of ``sheet_mesh_arrays``: the coloured triangles (point data ``name``)
    and the membrane segments."""
    import pyvista as pv
    points, faces, values, edges = sheet_mesh_arrays(x, network, output)
    tri = pv.PolyData(points, np.column_stack([np.full(len(faces), 3), faces]).ravel())
    tri.point_data[name] = values
    lines = pv.PolyData(points, lines=np.column_stack([np.full(len(edges), 2), edges]).ravel())
    return tri, lines


def render_sheet(path, x, network, output, *, title="", clim=None,
                 window_size=(1400, 900), label="sensor output [sim. units]"):
    """Write a PNG of the collective at positions x (N, 2) coloured by ``output`` (M, 6)."""
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista as pv
    pv.OFF_SCREEN = True
    tri, lines = sheet_polydata(x, network, output)
    pl = pv.Plotter(off_screen=True, window_size=list(window_size))
    try:
        pl.set_background("white")
        pl.add_mesh(tri, scalars="output", cmap="viridis", clim=clim, show_edges=False,
                    scalar_bar_args={"title": label, "color": "black", "vertical": False,
                                     "position_x": 0.25, "position_y": 0.03, "width": 0.5,
                                     "height": 0.06})
        pl.add_mesh(lines, color="black", line_width=1.0)
        from spring_model.network import SLEEVE
        sl = np.asarray(network.springs)[np.asarray(network.kind) == SLEEVE]
        if len(sl):    # the compliant sleeve, grey
            xs = np.column_stack([np.asarray(x, dtype=float), np.zeros(len(x))])
            pl.add_mesh(pv.PolyData(xs, lines=np.column_stack([np.full(len(sl), 2), sl]).ravel()),
                        color="grey", line_width=2.0)
        if title:
            pl.add_text(title, font_size=11, color="black")
        pl.view_xy()
        pl.enable_parallel_projection()
        pl.camera.zoom(1.0)
        pl.screenshot(str(path))
    finally:
        pl.close()
    return path


def render_strain_png(points, triangles, values, path, title="max principal strain"):
    """points (N, 2) deformed [mm], triangles (T, 3) int, values (T,) per cell -> PNG file
    (the FEM's strain field; raw arrays from ``fem_reference.run.deformed_strain_field``)."""
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista
    pyvista.OFF_SCREEN = True
    pts = np.column_stack([points, np.zeros(len(points))])
    faces = np.column_stack([np.full(len(triangles), 3), triangles]).ravel()
    grid = pyvista.PolyData(pts, faces)
    grid.cell_data[title] = np.asarray(values, dtype=float)
    pl = pyvista.Plotter(off_screen=True, window_size=(1200, 1000))
    try:
        pl.add_mesh(grid, scalars=title, cmap="viridis", show_edges=False,
                    scalar_bar_args={"title": title})
        pl.view_xy()
        pl.screenshot(str(path))
    finally:
        pl.close()
    return path


def render_fem_sensors(path, points, triangles, cell_values, sensor_xy, sensor_values, *,
                       title="", field_label="max principal strain",
                       sensor_label="membrane strain at the sensors", window_size=(1400, 1150)):
    """The FEM's deformed mesh (points (N, 2) [mm], triangles (T, 3)) in grey shades of a
    cell field (T,), and the sensors (K, 2) [mm] as discs coloured by the reported sensor
    measure (K,), on a colour scale spanning the sensors' own range so that their
    differences show; one colour bar each, placed so that titles and bars fit."""
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista as pv
    pv.OFF_SCREEN = True
    pts = np.column_stack([points, np.zeros(len(points))])
    grid = pv.PolyData(pts, np.column_stack([np.full(len(triangles), 3), triangles]).ravel())
    grid.cell_data[field_label] = np.asarray(cell_values, dtype=float)
    s = np.asarray(sensor_values, dtype=float)
    sp = pv.PolyData(np.column_stack([np.asarray(sensor_xy, float), np.full(len(s), 0.5)]))
    sp.point_data[sensor_label] = s
    lo, hi = float(s.min()), float(s.max())
    pad = 0.02 * (hi - lo or abs(hi) or 1.0)
    pl = pv.Plotter(off_screen=True, window_size=list(window_size))
    try:
        pl.set_background("white")
        fv = grid.cell_data[field_label]
        pl.add_mesh(grid, scalars=field_label, cmap="Greys", show_edges=False,
                    clim=(float(np.percentile(fv, 1)), float(np.percentile(fv, 99))),
                    scalar_bar_args={"title": f"{field_label} (mesh)", "color": "black",
                                     "vertical": True, "position_x": 0.86,
                                     "position_y": 0.25, "width": 0.05, "height": 0.5,
                                     "title_font_size": 14, "label_font_size": 12})
        pl.add_mesh(sp, scalars=sensor_label, cmap="viridis", clim=(lo - pad, hi + pad),
                    render_points_as_spheres=True, point_size=22,
                    scalar_bar_args={"title": sensor_label, "color": "black",
                                     "vertical": False, "position_x": 0.2,
                                     "position_y": 0.03, "width": 0.55, "height": 0.07,
                                     "title_font_size": 16, "label_font_size": 14,
                                     "fmt": "%.4f"})
        if title:
            pl.add_text(title, position="upper_edge", font_size=12, color="black")
        pl.view_xy()
        pl.enable_parallel_projection()
        pl.camera.zoom(0.85)
        pl.screenshot(str(path))
    finally:
        pl.close()
    return path
