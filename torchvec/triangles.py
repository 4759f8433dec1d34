"""Indexed triangle geometry shared by meshes and area lights: checked vertices and faces.

``Mesh`` (torchvec.scene) and ``AreaLight`` (torchvec.lights) are both triangle sets that
occlude and are seen by the camera; this base class holds what they share so that both
check their tensors the same way, with errors that name the argument.

Convention:
    A face ``(i0, i1, i2)`` has geometric normal ``n = (v1 - v0) x (v2 - v0)``; its FRONT is
    the side ``n`` points to, i.e. where the vertices appear counter-clockwise (Mitsuba 3).
"""

from __future__ import annotations

import torch

from .validation import as_float_tensor

__all__ = ["TriangleSet", "check_faces"]


def check_faces(faces, num_vertices: int, name: str = "faces") -> torch.Tensor:
    """Integer ``[F, 3]`` face indices (F >= 1, all in ``[0, num_vertices)``) as int64 CPU.

    Raises:
        TypeError: not integer.  ValueError: wrong shape, empty, index out of range.
    """
    if not isinstance(faces, torch.Tensor):
        try:
            faces = torch.as_tensor(faces, dtype=torch.int64)
        except (TypeError, ValueError, RuntimeError) as err:
            raise TypeError(f"{name} must be an integer tensor, got {type(faces).__name__}") from err
    if faces.dtype.is_floating_point or faces.dtype.is_complex or faces.dtype == torch.bool:
        raise TypeError(f"{name} must be an integer tensor, got dtype {faces.dtype}")
    if faces.dim() != 2 or faces.shape[1] != 3:
        raise ValueError(f"{name} must have shape [F, 3], got {list(faces.shape)}")
    if faces.shape[0] == 0:
        raise ValueError(f"{name} is empty: at least one triangle is needed")
    faces = faces.to("cpu", torch.int64)
    lo, hi = int(faces.min()), int(faces.max())
    if lo < 0 or hi >= num_vertices:
        raise ValueError(
            f"{name} index out of range: indices span [{lo}, {hi}] but vertices has {num_vertices} rows"
        )
    return faces


class TriangleSet:
    """Vertices ``[V, 3]`` (float, kept as given so they may require grad) and int64 faces ``[F, 3]``.

    Subclasses set ``self.name`` before calling :meth:`_init_geometry`.
    """

    name: str

    def _init_geometry(self, vertices, faces) -> None:
        self._vertices = as_float_tensor(vertices, "vertices", (None, 3))
        self._faces = check_faces(faces, self._vertices.shape[0])

    @property
    def vertices(self) -> torch.Tensor:
        return self._vertices

    @vertices.setter
    def vertices(self, value) -> None:
        v = as_float_tensor(value, "vertices", (None, 3))
        if int(self._faces.max()) >= v.shape[0]:
            raise ValueError(f"vertices has {v.shape[0]} rows but faces index vertex {int(self._faces.max())}")
        self._vertices = v

    @property
    def faces(self) -> torch.Tensor:
        return self._faces

    @faces.setter
    def faces(self, value) -> None:
        self._faces = check_faces(value, self._vertices.shape[0])

    @property
    def num_faces(self) -> int:
        return self._faces.shape[0]

    def triangles(self) -> torch.Tensor:
        """World-space triangles ``[F, 3, 3]`` (differentiable gather of ``vertices``).

        index_select, not ``vertices[faces]``: its backward sums each vertex's face
        gradients in face order (index_add), where indexing's (index_put with accumulate)
        adds them with atomics across threads, so that gradients changed from run to run."""
        return self._vertices.index_select(0, self._faces.reshape(-1)).view(-1, 3, 3)

    def face_normals(self) -> torch.Tensor:
        """Unnormalised front normals ``(v1 - v0) x (v2 - v0)``, ``[F, 3]``, differentiable."""
        t = self.triangles()
        return torch.linalg.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0], dim=1)

    def _validate_geometry(self, what: str) -> None:
        as_float_tensor(self._vertices, f"vertices of {what} '{self.name}'", (None, 3))
        check_faces(self._faces, self._vertices.shape[0], f"faces of {what} '{self.name}'")
