"""Plane-strain hyperelastic FEM reference of Foambot collectives (dolfinx).

Import order matters when rendering: in a process that renders with pyvista/VTK, import
pyvista before anything that imports dolfinx (dolfinx 0.5.2 loads its libraries with
RTLD_GLOBAL). This package's ``__init__`` imports neither.

Entry points: ``run.run_configuration`` (result record and solved model),
``run.deformed_strain_field`` (raw arrays for a render), ``loadcell.loadcell_fem``; the
checks run on it are in ``studies``; version differences live in ``compat``. Files are
written by the application (``foamsim.fem_output``).
"""
