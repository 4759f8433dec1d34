"""Surface materials: Lambertian, GGX rough conductor, perfect mirror and a two-sided wrapper.

Parameters are plain torch tensors kept as given, so a training loop can replace one
between renders (``mat.alpha = a0 + delta`` with ``delta.requires_grad_()``) and receive
gradients in it. Values are checked when set and again by :meth:`Material.validate` (tensors
can be edited in place), with errors that name the argument.

Convention:
    Semantics follow Mitsuba 3's BSDFs of the same name (``diffuse``, ``roughconductor`` with
    ``distribution="ggx"`` and ``material="none"``, ``conductor`` with ``material="none"``,
    ``twosided``). A one-sided material shades only the FRONT of a face (the side its normal
    ``(v1 - v0) x (v2 - v0)`` points to, i.e. counter-clockwise winding); its back is black.
    :class:`TwoSided` shades both sides with the normal flipped toward the viewer.
    Colours are linear RGB ``[3]`` for the whole object or ``[F, 3]`` one per face.

    ``render(mode="albedo")`` shows :meth:`Material.face_base_color`: the albedo for
    :class:`Diffuse`, ``specular_reflectance`` for the conductors and the wrapped material's
    colour for :class:`TwoSided` (Mitsuba's ``aov`` albedo agrees for ``diffuse`` and
    ``twosided`` but reports ``pi x BRDF`` at normal incidence for conductors, which is not a
    colour; torchvec shows the reflectance instead).
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import torch

from .validation import as_float_tensor, check_name

__all__ = ["Material", "Diffuse", "RoughConductor", "Conductor", "TwoSided", "check_material"]


def _rgb(value, name: str) -> torch.Tensor:
    """``[3]`` or ``[F, 3]`` finite float tensor (a tensor is kept as is)."""
    if isinstance(value, torch.Tensor) and value.dim() == 2:
        return as_float_tensor(value, name, (None, 3))
    return as_float_tensor(value, name, (3,))


def _per_face(value: torch.Tensor, num_faces: int, what: str, owner: str, object_rank: int) -> torch.Tensor:
    """Broadcast a per-object parameter (rank ``object_rank``) to ``num_faces`` rows, or check
    that a per-face one (rank ``object_rank + 1``) has ``num_faces`` rows."""
    if value.dim() > object_rank:
        if value.shape[0] != num_faces:
            raise ValueError(
                f"{what} of '{owner}' has {value.shape[0]} rows but its mesh has "
                f"{num_faces} faces (per-face {what} must have one row per face)"
            )
        return value
    return value.unsqueeze(0).expand(num_faces, *value.shape)


class _Parameter:
    """A material parameter, one value per mesh or one row per face, checked when set.

    ``check(value, name)`` returns the tensor; ``object_rank`` is the rank of a per-mesh
    value (0 for a scalar like alpha, 1 for an RGB colour). The tensor lives in the
    instance as ``_<name>``.
    """

    def __init__(self, check, object_rank: int):
        self.check, self.object_rank = check, object_rank

    def __set_name__(self, owner, name: str) -> None:
        self.name, self.slot = name, "_" + name

    def __get__(self, obj, objtype=None):
        return self if obj is None else getattr(obj, self.slot)

    def __set__(self, obj, value) -> None:
        setattr(obj, self.slot, self.check(value, self.name))

    def per_face(self, obj, num_faces: int) -> torch.Tensor:
        """``[num_faces, ...]``: a broadcast view of a per-mesh value, or the checked rows."""
        return _per_face(getattr(obj, self.slot), num_faces, self.name, obj.name, self.object_rank)

    def validate(self, obj, num_faces: int) -> None:
        self.check(getattr(obj, self.slot), f"{self.name} of material '{obj.name}'")
        self.per_face(obj, num_faces)

    def describe(self, obj) -> str:
        v = getattr(obj, self.slot)
        if v.dim() > self.object_rank:
            return f"per-face {list(v.shape)}"
        return str(v.tolist() if v.dim() else float(v))


class Material(ABC):
    """Abstract base class of the materials.

    Attributes:
        name: str.
        two_sided: False for a one-sided material, True for :class:`TwoSided`.
    """

    name: str
    two_sided = False
    #: Names of the class's :class:`_Parameter` attributes, in order.
    _parameters: tuple[str, ...] = ()

    def _face(self, parameter: str, num_faces: int) -> torch.Tensor:
        return getattr(type(self), parameter).per_face(self, num_faces)

    def tensors(self) -> list[torch.Tensor]:
        """The float parameter tensors (for dtype decisions and checks)."""
        return [getattr(self, p) for p in self._parameters]

    @abstractmethod
    def face_base_color(self, num_faces: int) -> torch.Tensor:
        """The colour ``render(mode="albedo")`` shows, ``[num_faces, 3]`` (differentiable)."""

    def validate(self, num_faces: int) -> None:
        """Re-check every parameter (finite, shape, per-face rows == ``num_faces``)."""
        for p in self._parameters:
            getattr(type(self), p).validate(self, num_faces)

    def __repr__(self) -> str:
        params = "".join(f", {p}={getattr(type(self), p).describe(self)}" for p in self._parameters)
        return f"{type(self).__name__}(name={self.name!r}{params})"


class Diffuse(Material):
    """A diffuse (Lambertian) material: radiance ``albedo / pi * irradiance`` on its front.

    Args:
        albedo: float ``[3]`` RGB for the whole mesh, or ``[F, 3]`` one RGB per face of the
            mesh it is attached to (checked against the mesh's face count). Numbers or
            sequences are turned into float32 tensors; a tensor is kept as is, so it may
            require grad. Default 0.5 grey, as Mitsuba 3's ``diffuse``.
        name: object name.

    Attributes:
        albedo: the tensor; may be replaced between renders.
        name: str.

    Raises:
        TypeError, ValueError: not a float tensor/numbers, wrong shape, NaN/inf.

    Example:
        >>> Diffuse([0.8, 0.2, 0.1]).albedo.shape
        torch.Size([3])
    """

    albedo = _Parameter(_rgb, 1)
    _parameters = ("albedo",)

    def __init__(self, albedo=(0.5, 0.5, 0.5), name: str = "diffuse"):
        self.name = check_name(name, "Diffuse")
        self.albedo = albedo

    @property
    def per_face(self) -> bool:
        """True when ``albedo`` holds one colour per face (``[F, 3]``)."""
        return self._albedo.dim() == 2

    def face_albedo(self, num_faces: int) -> torch.Tensor:
        """Albedo per face ``[num_faces, 3]`` (a broadcast view for a per-mesh colour)."""
        return self._face("albedo", num_faces)

    def face_base_color(self, num_faces: int) -> torch.Tensor:
        return self.face_albedo(num_faces)


def _alpha(value, name: str) -> torch.Tensor:
    """GGX alpha: float ``[]`` or ``[F]`` in ``(0, 1]`` (a number becomes a float32 0-d tensor)."""
    if isinstance(value, torch.Tensor) and value.dim() == 1:
        a = as_float_tensor(value, name, (None,))
    else:
        a = as_float_tensor(value, name, ())
    d = a.detach()
    if not bool(((d > 0) & (d <= 1)).all()):
        raise ValueError(f"{name} must lie in (0, 1] (GGX alpha), got values in [{float(d.min())}, {float(d.max())}]")
    return a


class RoughConductor(Material):
    """GGX microfacet reflector, as Mitsuba 3's ``roughconductor`` with ``material="none"``.

    Shaded with Linearly Transformed Cosines (``torchvec.shading.ltc``): the reflected
    radiance is ``specular_reflectance x`` the integral of the GGX BRDF x cosine (Fresnel 1)
    over the light.

    Args:
        alpha: GGX roughness ``alpha`` (Mitsuba's ``alpha``, the square of the LTC table's
            roughness), a number or float tensor ``[]`` for the whole mesh or ``[F]`` one per
            face; every value in ``(0, 1]``. Default 0.1 (Mitsuba's default).
        specular_reflectance: float ``[3]`` or ``[F, 3]`` RGB factor (Mitsuba's
            ``specular_reflectance``), default 1.
        name: object name.

    Attributes:
        alpha, specular_reflectance: the tensors; may be replaced between renders.
        name: str.

    Raises:
        TypeError, ValueError: bad type/shape, NaN/inf, alpha outside ``(0, 1]``.

    Example:
        >>> RoughConductor(0.3).face_alpha(2).tolist()
        [0.30000001192092896, 0.30000001192092896]
    """

    alpha = _Parameter(_alpha, 0)
    specular_reflectance = _Parameter(_rgb, 1)
    _parameters = ("alpha", "specular_reflectance")

    def __init__(self, alpha=0.1, specular_reflectance=(1.0, 1.0, 1.0), name: str = "roughconductor"):
        self.name = check_name(name, "RoughConductor")
        self.alpha = alpha
        self.specular_reflectance = specular_reflectance

    def face_alpha(self, num_faces: int) -> torch.Tensor:
        """GGX alpha per face ``[num_faces]`` (a broadcast view for a per-mesh value)."""
        return self._face("alpha", num_faces)

    def face_specular(self, num_faces: int) -> torch.Tensor:
        """Specular reflectance per face ``[num_faces, 3]``."""
        return self._face("specular_reflectance", num_faces)

    def face_base_color(self, num_faces: int) -> torch.Tensor:
        return self.face_specular(num_faces)


class Conductor(Material):
    """Perfect mirror, as Mitsuba 3's ``conductor`` with ``material="none"``.

    Renderers may refuse it for now (it needs reflected visibility, a later issue).

    Args:
        specular_reflectance: float ``[3]`` or ``[F, 3]`` RGB factor, default 1.
        name: object name.

    Attributes:
        specular_reflectance, name: may be replaced between renders.

    Raises:
        TypeError, ValueError: bad type/shape, NaN/inf.
    """

    specular_reflectance = _Parameter(_rgb, 1)
    _parameters = ("specular_reflectance",)

    def __init__(self, specular_reflectance=(1.0, 1.0, 1.0), name: str = "conductor"):
        self.name = check_name(name, "Conductor")
        self.specular_reflectance = specular_reflectance

    def face_specular(self, num_faces: int) -> torch.Tensor:
        """Specular reflectance per face ``[num_faces, 3]``."""
        return self._face("specular_reflectance", num_faces)

    def face_base_color(self, num_faces: int) -> torch.Tensor:
        return self.face_specular(num_faces)


class TwoSided(Material):
    """Shades both sides of a face with ``material``, the normal flipped toward the viewer.

    As Mitsuba 3's ``twosided`` with one nested BSDF (the same material on both sides).

    Args:
        material: a one-sided :class:`Diffuse`, :class:`RoughConductor` or :class:`Conductor`
            (not another :class:`TwoSided`).
        name: object name.

    Attributes:
        material: the wrapped material; may be replaced between renders.
        name: str.
        two_sided: True.

    Raises:
        TypeError: ``material`` is not a one-sided material.

    Example:
        >>> TwoSided(Diffuse([1.0, 0.0, 0.0])).material.albedo.tolist()
        [1.0, 0.0, 0.0]
    """

    two_sided = True

    def __init__(self, material: Material, name: str = "twosided"):
        self.name = check_name(name, "TwoSided")
        self.material = material

    @property
    def material(self) -> Material:
        return self._material

    @material.setter
    def material(self, value) -> None:
        if isinstance(value, TwoSided):
            raise TypeError("material of TwoSided must be a one-sided material, got another TwoSided")
        if not isinstance(value, Material):
            raise TypeError(
                f"material of TwoSided must be a torchvec.Diffuse, RoughConductor or Conductor, got {type(value).__name__}"
            )
        self._material = value

    def face_base_color(self, num_faces: int) -> torch.Tensor:
        return self._material.face_base_color(num_faces)

    def tensors(self) -> list[torch.Tensor]:
        return self._material.tensors()

    def validate(self, num_faces: int) -> None:
        self._material.validate(num_faces)

    def __repr__(self) -> str:
        return f"TwoSided(name={self.name!r}, material={self._material!r})"


def check_material(value, what: str = "material", allow_none: bool = False):
    """``value`` if it is a material (or None when ``allow_none``), else TypeError naming ``what``."""
    if value is None and allow_none:
        return None
    if not isinstance(value, Material):
        allowed = "torchvec.Diffuse, RoughConductor, Conductor or TwoSided" + (" or None" if allow_none else "")
        raise TypeError(f"{what} must be a {allowed}, got {type(value).__name__}")
    return value
