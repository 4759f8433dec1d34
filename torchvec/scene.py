"""Scene model for the renderers: meshes, lights, the camera and the scene that holds them.

Everything is plain torch tensors so that a training loop can swap an attribute between
renders (``mesh.vertices = v0 + offset`` with ``offset.requires_grad_()``) and receive
gradients in it. Inputs are checked when set (and again at render time, since tensors can
be changed in place) with errors that name the argument. Materials live in
``torchvec.materials`` and lights in ``torchvec.lights``; ``Diffuse`` is re-exported here so
that ``from torchvec.scene import Diffuse`` keeps working.

Convention:
    World space is right-handed and unit-free. Colours are linear RGB, channel order R, G, B.
    A face's FRONT is the side of ``(v1 - v0) x (v2 - v0)`` (counter-clockwise winding, as
    Mitsuba 3): one-sided materials shade and area lights emit only there. Primary
    visibility ignores winding (no back-face culling): every face of every mesh and area
    light occludes.
    *Objects* are ``scene.meshes`` followed by ``scene.lights``; object ``o < len(meshes)`` is
    ``meshes[o]``, otherwise ``lights[o - len(meshes)]``. *Global faces* number the faces of
    all objects in that order (point lights own none); this is the row order of
    :meth:`Scene.geometry` and of the renderer's face ids.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Sequence

import torch

from .camera import Camera
from .lights import AreaLight, PointLight
from .materials import Diffuse, Material, check_material
from .triangles import TriangleSet
from .validation import as_float_tensor, check_name

__all__ = ["Diffuse", "Mesh", "Scene", "SceneGeometry"]


class Mesh(TriangleSet):
    """A triangle mesh with a material.

    Args:
        vertices: float ``[V, 3]`` world-space positions (float32 or float64; a tensor is kept
            as is so it may require grad or be a function of one).
        faces: integer ``[F, 3]`` vertex indices into ``vertices`` (stored as int64).
        material: a :class:`~torchvec.materials.Diffuse`, ``RoughConductor``, ``Conductor``
            or ``TwoSided`` (default: 0.5 grey Diffuse). Per-face parameters must have ``F`` rows.
        name: object name.

    Attributes:
        vertices, faces, material, name: may be replaced between renders; setters check them.

    Raises:
        TypeError, ValueError: bad dtype/shape, NaN/inf, no faces, indices out of range,
            a material of the wrong type.

    Example:
        >>> v = torch.tensor([[0., 0, 0], [1, 0, 0], [0, 1, 0]])
        >>> Mesh(v, torch.tensor([[0, 1, 2]])).num_faces
        1
    """

    def __init__(self, vertices, faces, material: Material | None = None, name: str = "mesh"):
        self.name = check_name(name, "Mesh")
        self._init_geometry(vertices, faces)
        self.material = Diffuse() if material is None else material

    @property
    def material(self) -> Material:
        return self._material

    @material.setter
    def material(self, value) -> None:
        self._material = check_material(value, "material")

    def tensors(self) -> list[torch.Tensor]:
        """The float tensors: vertices and the material's parameters."""
        return [self._vertices] + self._material.tensors()

    def validate(self) -> None:
        """Re-check everything (tensors may have been edited in place since they were set)."""
        self._validate_geometry("mesh")
        self._material.validate(self.num_faces)

    def __repr__(self) -> str:
        return (
            f"Mesh(name={self.name!r}, vertices=[{self._vertices.shape[0]}, 3] {self._vertices.dtype}, "
            f"faces=[{self.num_faces}, 3], material={self._material!r})"
        )


@dataclass
class SceneGeometry:
    """Every triangle of a scene in one table: meshes in order, then area lights.

    Built fresh by :meth:`Scene.geometry` (at render time), so it reflects the current tensors.

    Attributes:
        triangles: float64 ``[F_all, 3, 3]`` world-space vertices, differentiable in every
            mesh's and light's ``vertices``; winding kept (front = ``(v1-v0) x (v2-v0)``).
        object_index: int64 ``[F_all]``: the object of each row, an index into
            ``scene.meshes`` or ``len(scene.meshes) + i`` for ``scene.lights[i]``.
        face_index: int64 ``[F_all]``: the face within that object.
        emitter: int64 ``[F_all]``: ``i`` for rows of the area light ``scene.lights[i]``, else -1.
        face_offsets: int64 ``[O + 1]`` with ``O = len(meshes) + len(lights)``: object ``o``
            owns rows ``face_offsets[o]:face_offsets[o + 1]`` (point lights own none).
        materials: ``O`` entries, the material of each object; None for an emit-only area
            light and for point lights.
        objects: ``O`` entries, the objects themselves (meshes, then lights).
    """

    triangles: torch.Tensor
    object_index: torch.Tensor
    face_index: torch.Tensor
    emitter: torch.Tensor
    face_offsets: torch.Tensor
    materials: list
    objects: list

    @property
    def num_faces(self) -> int:
        return self.triangles.shape[0]


class Scene:
    """Meshes, lights, one camera and a background colour.

    Args:
        meshes: a :class:`Mesh` or a sequence of them (at least one).
        lights: a sequence of :class:`~torchvec.lights.AreaLight` / ``PointLight`` (kept as a
            tuple). Area lights are geometry too: ``mode="albedo"`` draws them with their
            material's colour (black when they have none).
        camera: the :class:`~torchvec.camera.Camera` to render from (keyword).
        background: float ``[3]`` RGB seen where no surface is (default black). Tensor kept as
            is, so it may require grad.
        name: object name.
        metadata: free-form dict about where the scene came from (``load_mitsuba`` records
            the source file, parameters, integrator and sampler there); copied.

    Attributes:
        meshes (list), lights (tuple), camera, background, name, metadata: may be replaced
            between renders.

    Raises:
        TypeError, ValueError: no mesh, an entry of the wrong type, a bad background.

    Example:
        >>> cam = Camera.look_at(torch.tensor([0., 0, 3]), torch.zeros(3), torch.tensor([0., 1, 0]),
        ...                      fov=40.0, width=8, height=8)
        >>> m = Mesh(torch.tensor([[0., 0, 0], [1, 0, 0], [0, 1, 0]]), torch.tensor([[0, 1, 2]]))
        >>> Scene([m], camera=cam).num_faces
        1
    """

    def __init__(
        self,
        meshes: Mesh | Sequence[Mesh],
        lights: Iterable = (),
        *,
        camera: Camera,
        background=(0.0, 0.0, 0.0),
        name: str = "scene",
        metadata: dict | None = None,
    ):
        self.name = check_name(name, "Scene")
        self.metadata = dict(metadata or {})
        self.meshes = meshes
        self.lights = lights
        self.camera = camera
        self.background = background

    @property
    def meshes(self) -> list[Mesh]:
        return self._meshes

    @meshes.setter
    def meshes(self, value) -> None:
        if isinstance(value, Mesh):
            value = [value]
        try:
            value = list(value)
        except TypeError as err:
            raise TypeError(f"meshes must be a Mesh or a sequence of Mesh, got {type(value).__name__}") from err
        if not value:
            raise ValueError("meshes is empty: a Scene needs at least one Mesh")
        for i, m in enumerate(value):
            if not isinstance(m, Mesh):
                raise TypeError(f"meshes[{i}] must be a torchvec.Mesh, got {type(m).__name__}")
        self._meshes = value

    @property
    def lights(self) -> tuple:
        return self._lights

    @lights.setter
    def lights(self, value) -> None:
        if isinstance(value, (AreaLight, PointLight)):
            value = (value,)
        try:
            value = tuple(value)
        except TypeError as err:
            raise TypeError(f"lights must be a sequence of AreaLight/PointLight, got {type(value).__name__}") from err
        for i, light in enumerate(value):
            if not isinstance(light, (AreaLight, PointLight)):
                raise TypeError(f"lights[{i}] must be a torchvec.AreaLight or PointLight, got {type(light).__name__}")
        self._lights = value

    @property
    def camera(self) -> Camera:
        return self._camera

    @camera.setter
    def camera(self, value) -> None:
        if not isinstance(value, Camera):
            raise TypeError(f"camera must be a torchvec.Camera, got {type(value).__name__}")
        self._camera = value

    @property
    def background(self) -> torch.Tensor:
        return self._background

    @background.setter
    def background(self, value) -> None:
        self._background = as_float_tensor(value, "background", (3,))

    @property
    def area_lights(self) -> list[AreaLight]:
        """The :class:`~torchvec.lights.AreaLight` entries of ``lights``, in order."""
        return [light for light in self._lights if isinstance(light, AreaLight)]

    def objects(self) -> list:
        """Meshes then lights: the objects that object indices and face offsets refer to."""
        return [*self._meshes, *self._lights]

    @property
    def num_faces(self) -> int:
        """Total number of faces over all meshes and area lights (the global faces)."""
        return sum(o.num_faces for o in self.objects() if isinstance(o, TriangleSet))

    def face_offsets(self) -> torch.Tensor:
        """int64 ``[O + 1]``: object ``o`` (meshes then lights) owns global faces
        ``offsets[o]:offsets[o+1]``; without lights, ``[M + 1]`` over the meshes."""
        counts = [o.num_faces if isinstance(o, TriangleSet) else 0 for o in self.objects()]
        return torch.cumsum(torch.tensor([0] + counts, dtype=torch.int64), 0)

    def geometry(self) -> SceneGeometry:
        """All triangles of the meshes, then of the area lights, with their origin.

        Returns:
            :class:`SceneGeometry` (float64 triangles, differentiable in the vertices).
        """
        objects = self.objects()
        num_meshes = len(self._meshes)
        tris, obj, face, emitter = [], [], [], []
        for o, item in enumerate(objects):
            if not isinstance(item, TriangleSet):
                continue
            f = item.num_faces
            tris.append(item.triangles().to(torch.float64))
            obj.append(torch.full((f,), o, dtype=torch.int64))
            face.append(torch.arange(f, dtype=torch.int64))
            emitter.append(torch.full((f,), o - num_meshes if o >= num_meshes else -1, dtype=torch.int64))
        materials = [getattr(item, "material", None) for item in objects]
        return SceneGeometry(
            torch.cat(tris), torch.cat(obj), torch.cat(face), torch.cat(emitter), self.face_offsets(), materials, objects
        )

    def validate(self) -> None:
        """Re-check every mesh, light, the camera and the background."""
        for item in self.objects():
            item.validate()
        self._camera.validate()
        as_float_tensor(self._background, "background", (3,))

    def float_dtype(self) -> torch.dtype:
        """float64 if any float input of the scene is float64, else float32."""
        tensors = [self._background, *self._camera.tensors()]
        for item in self.objects():
            tensors += item.tensors()
        return torch.float64 if any(t.dtype == torch.float64 for t in tensors) else torch.float32

    def __repr__(self) -> str:
        return (
            f"Scene(name={self.name!r}, meshes={[m.name for m in self._meshes]}, "
            f"lights={[light.name for light in self._lights]}, camera={self._camera.name!r})"
        )
