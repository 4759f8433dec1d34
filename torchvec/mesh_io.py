"""Mesh loading through trimesh (OBJ, PLY, STL, OFF, GLB, ...) into a ``torchvec.Mesh``."""

from __future__ import annotations

import os

import numpy as np
import torch

from .materials import Material
from .scene import Mesh

__all__ = ["load_mesh"]


def load_mesh(path, material: Material | None = None, name: str | None = None, *, dtype=torch.float32) -> Mesh:
    """Load a triangle mesh file as a :class:`~torchvec.scene.Mesh`.

    Uses ``trimesh.load(path, process=False, force='mesh')``: vertices keep the file's order
    (no merging or reordering, so per-face data stays aligned with the file), polygons are
    triangulated and multi-object files are concatenated.

    Args:
        path: file path (str or ``os.PathLike``).
        material: material of the mesh (any ``torchvec.materials`` material; default 0.5 grey ``Diffuse``).
        name: mesh name (default: the file name without extension).
        dtype: float dtype of the vertices (float32 default, float64 for gradcheck).

    Returns:
        Mesh with vertices ``[V, 3]`` of ``dtype`` and int64 faces ``[F, 3]``.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        ValueError: the file holds no triangles, or trimesh cannot read it.
    """
    import trimesh

    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"path: no such mesh file: {path!r}")
    try:
        tm = trimesh.load(path, process=False, force="mesh")
    except Exception as err:  # trimesh raises many types for unreadable files
        raise ValueError(f"path: trimesh could not read {path!r}: {err}") from err
    faces = np.asarray(getattr(tm, "faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    if faces.shape[0] == 0:
        raise ValueError(f"path: {path!r} holds no triangles")
    vertices = torch.as_tensor(np.asarray(tm.vertices, dtype=np.float64), dtype=dtype)
    if name is None:
        name = os.path.splitext(os.path.basename(path))[0] or "mesh"
    return Mesh(vertices, torch.from_numpy(faces), material, name=name)
