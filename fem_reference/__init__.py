"""Plane-strain hyperelastic FEM reference of Foambot collectives (dolfinx).

Import order matters when rendering: import ``fem_reference.render`` (pyvista/VTK) before
anything that imports dolfinx. This package's ``__init__`` imports neither.

Entry points: ``run.run_configuration`` / ``run.write_outputs``, ``cli.add_fem_parser`` /
``cli.run_fem``, ``loadcell.loadcell_fem``; version differences live in ``compat``.
"""
