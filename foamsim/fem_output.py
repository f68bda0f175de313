"""``foamsim fem`` outputs: fem.json, fem.xdmf (+ .h5) and fem_strain.png of a solved Model,
written into a staging directory (on every MPI rank's shared file system) and moved into
place only when everything was written."""
from __future__ import annotations

import json
from pathlib import Path


def write_fem_outputs(rec: dict, model, tmp: Path, *, png: bool = True) -> list[str]:
    """Write the outputs of ``model`` (solved) and its record ``rec`` into the staging
    directory ``tmp`` (the same path on every rank). Collective over ``model.comm``."""
    from dolfinx.io import XDMFFile
    from fem_reference import compat
    from fem_reference.results import fields
    from fem_reference.run import deformed_strain_field
    comm = model.comm
    fs = fields(model)
    with XDMFFile(comm, str(tmp / "fem.xdmf"), "w") as f:
        f.write_mesh(model.msh)
        for fn in fs:
            f.write_function(fn)
    compat.fix_xdmf_namespace(tmp / "fem.xdmf", comm)
    files = ["fem.json", "fem.xdmf", "fem.h5"]
    emax = [f for f in fs if f.name == "max_principal_strain"][0]
    data = deformed_strain_field(model, emax) if png else None
    if comm.rank == 0:
        if png:
            from .render import render_strain_png
            render_strain_png(*data, tmp / "fem_strain.png")
            files.append("fem_strain.png")
        (tmp / "fem.json").write_text(json.dumps(rec, indent=1) + "\n")
    comm.Barrier()
    return files
