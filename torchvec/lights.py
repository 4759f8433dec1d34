"""Light sources: polygonal area lights (triangle meshes) and point lights.

An :class:`AreaLight` is geometry too: it occludes other lights and surfaces and is seen
directly by the camera, so ``Scene.geometry()`` lists its faces after the meshes'. Tensors
are kept as given (they may require grad) and may be replaced between renders.

Convention:
    A face emits its constant ``radiance`` (linear RGB, W sr^-1 m^-2 in the scene's units,
    as Mitsuba 3's ``area`` emitter) from its FRONT side only, the side its normal
    ``(v1 - v0) x (v2 - v0)`` points to (counter-clockwise winding); the back emits nothing.
    A patterned light is many faces with a per-face ``radiance [F, 3]``.
"""

from __future__ import annotations

import torch

from .materials import Material, _per_face, _rgb, check_material
from .triangles import TriangleSet
from .validation import as_float_tensor, check_name

__all__ = ["AreaLight", "PointLight"]


class AreaLight(TriangleSet):
    """A triangle mesh emitting constant radiance per face from its front side.

    Args:
        vertices: float ``[V, 3]`` world-space positions (a tensor is kept as is, so it may
            require grad or be a function of one).
        faces: integer ``[F, 3]`` vertex indices (stored as int64).
        radiance: float ``[3]`` RGB for every face or ``[F, 3]`` one per face (Mitsuba's
            ``radiance``); numbers become float32.
        material: None (the light only emits; its surface is black) or a material that
            also reflects light (Mitsuba gives every emitter shape a BSDF). ``render(mode=
            "albedo")`` shows the material's colour, black for None.
        name: object name.

    Attributes:
        vertices, faces, radiance, material, name: may be replaced between renders.

    Raises:
        TypeError, ValueError: bad dtype/shape, NaN/inf, no faces, indices out of range,
            per-face radiance with the wrong number of rows, a material of the wrong type.

    Example:
        >>> v = torch.tensor([[0., 0, 1], [1, 0, 1], [0, 1, 1]])
        >>> AreaLight(v, torch.tensor([[0, 2, 1]]), radiance=[5.0, 5.0, 5.0]).face_radiance().shape
        torch.Size([1, 3])
    """

    def __init__(self, vertices, faces, radiance=(1.0, 1.0, 1.0), material: Material | None = None, name: str = "area_light"):
        self.name = check_name(name, "AreaLight")
        self._init_geometry(vertices, faces)
        self.radiance = radiance
        self.material = material

    @property
    def radiance(self) -> torch.Tensor:
        return self._radiance

    @radiance.setter
    def radiance(self, value) -> None:
        radiance = _rgb(value, "radiance")
        _per_face(radiance, self.num_faces, "radiance", self.name, 1)
        self._radiance = radiance

    @property
    def material(self) -> Material | None:
        return self._material

    @material.setter
    def material(self, value) -> None:
        self._material = check_material(value, "material", allow_none=True)

    def face_radiance(self) -> torch.Tensor:
        """Radiance per face ``[F, 3]`` (a broadcast view for a single colour)."""
        return _per_face(self._radiance, self.num_faces, "radiance", self.name, 1)

    def tensors(self) -> list[torch.Tensor]:
        """The float tensors: vertices, radiance and the material's parameters."""
        return [self._vertices, self._radiance] + ([] if self._material is None else self._material.tensors())

    def validate(self) -> None:
        """Re-check everything (tensors may have been edited in place since they were set)."""
        self._validate_geometry("area light")
        _rgb(self._radiance, f"radiance of area light '{self.name}'")
        self.face_radiance()
        if self._material is not None:
            self._material.validate(self.num_faces)

    def __repr__(self) -> str:
        r = self._radiance.tolist() if self._radiance.dim() == 1 else f"per-face [{self._radiance.shape[0]}, 3]"
        return (
            f"AreaLight(name={self.name!r}, vertices=[{self._vertices.shape[0]}, 3] {self._vertices.dtype}, "
            f"faces=[{self.num_faces}, 3], radiance={r}, material={self._material!r})"
        )


class PointLight:
    """An isotropic point light, as Mitsuba 3's ``point`` emitter.

    Renderers may refuse it (a point light casts hard shadows, which have no area to
    integrate); it exists so that Mitsuba scenes holding one load.

    Args:
        position: float ``[3]`` world-space position.
        intensity: float ``[3]`` RGB radiant intensity (W sr^-1, Mitsuba's ``intensity``).
        name: object name.

    Attributes:
        position, intensity, name: may be replaced between renders.

    Raises:
        TypeError, ValueError: bad dtype/shape, NaN/inf.
    """

    def __init__(self, position, intensity=(1.0, 1.0, 1.0), name: str = "point_light"):
        self.name = check_name(name, "PointLight")
        self.position = position
        self.intensity = intensity

    @property
    def position(self) -> torch.Tensor:
        return self._position

    @position.setter
    def position(self, value) -> None:
        self._position = as_float_tensor(value, "position", (3,))

    @property
    def intensity(self) -> torch.Tensor:
        return self._intensity

    @intensity.setter
    def intensity(self, value) -> None:
        self._intensity = as_float_tensor(value, "intensity", (3,))

    def tensors(self) -> list[torch.Tensor]:
        """The float tensors: position and intensity."""
        return [self._position, self._intensity]

    def validate(self) -> None:
        """Re-check both tensors."""
        as_float_tensor(self._position, f"position of point light '{self.name}'", (3,))
        as_float_tensor(self._intensity, f"intensity of point light '{self.name}'", (3,))

    def __repr__(self) -> str:
        return f"PointLight(name={self.name!r}, position={self._position.tolist()}, intensity={self._intensity.tolist()})"
