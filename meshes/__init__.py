"""gmsh meshes of Foambot collectives in the spring model's packing and numbering.

``spec_for_layout(layout, sleeve=..., h=...)`` -> MeshSpec; ``build_mesh(spec)`` -> cached
.msh path. Tag numbering: ``meshes.geometry``.
"""
from .geometry import (MeshSpec, spec_for_layout, contact_list, base, sector_tag, patch_tag,
                       cavity_tag, arc_tag, module_of_tag, SLEEVE)

__all__ = ["MeshSpec", "spec_for_layout", "contact_list", "base", "sector_tag", "patch_tag",
           "cavity_tag", "arc_tag", "module_of_tag", "SLEEVE", "build_mesh", "mesh_layout"]


def __getattr__(name):   # gmsh is imported only when a mesh is built
    if name in ("build_mesh", "mesh_layout", "MeshError", "cache_dir"):
        from . import builder
        return getattr(builder, name)
    raise AttributeError(name)
