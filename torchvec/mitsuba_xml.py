"""``load_mitsuba``: the subset of Mitsuba 3's scene XML that torchvec can represent, as a Scene.

Users take existing Mitsuba scenes and compare renderers, so whatever torchvec cannot
render *the same way* is refused with a ``ValueError`` naming the file, line and element,
instead of being approximated silently. File-format details (line numbers, ``$param``
substitution, typed properties, transforms) are in ``torchvec.mitsuba_parse``.

Supported (Mitsuba 3 semantics and defaults):
    * ``<scene version="M.m.p">`` with M >= 2; ``<default name value>`` and ``$name``
      substitution, overridden by ``load_mitsuba(path, name=value)``.
    * ``<sensor type="perspective">``: ``fov``, ``fov_axis``, ``focal_length`` (Mitsuba's
      default ``50mm`` when neither is given; it is a diagonal fov over a 36 x 24 mm
      frame), ``near_clip``, ``far_clip``, a rigid ``to_world`` (Mitsuba itself refuses
      scale; a mirroring transform is refused because ``torchvec.Camera`` is a look-at
      frame); ``<film type="hdrfilm">`` ``width``/``height`` with ``<rfilter type="box">``
      (required: Mitsuba's default filter is a Gaussian, torchvec integrates a box
      exactly); any ``<sampler>`` (recorded in ``scene.metadata``, otherwise ignored).
    * ``<shape>`` ``obj`` / ``ply`` (read by trimesh, ``filename`` relative to the XML
      file), ``rectangle`` (``[-1, 1]^2`` at ``z = 0``, front ``+z``), ``cube``
      (``[-1, 1]^3``, Mitsuba's own 24 vertices and 12 outward faces); ``to_world``
      (applied to the vertices, so a mirroring transform flips the front side exactly as in
      Mitsuba); ``flip_normals`` (reverses the winding, i.e. swaps front and back).
      ``face_normals`` is accepted and has no effect: torchvec always shades with the
      geometric (face) normal, whereas Mitsuba interpolates vertex normals when it is false.
    * ``<bsdf>`` ``diffuse`` (``reflectance``), ``roughconductor`` (``distribution="ggx"``
      required, since Mitsuba's default is Beckmann; ``alpha`` or equal ``alpha_u``/
      ``alpha_v``; ``material="none"``; ``specular_reflectance``), ``conductor``
      (``material="none"``, ``specular_reflectance``), ``twosided`` with one nested BSDF.
      Colours are constant ``<rgb>``, ``<float>`` or one-value ``<spectrum>``.
    * ``<emitter type="area">`` inside a shape (``radiance``): the shape becomes an
      :class:`~torchvec.lights.AreaLight` whose material is the shape's BSDF, or None (emit
      only) when it has none, since Mitsuba gives emitters a black ``diffuse`` by default;
      ``<emitter type="point">`` (``position`` or a
      ``to_world`` translation, ``intensity``). ``sampling_weight`` is ignored (sampling only).
    * ``<ref id>`` to any BSDF defined anywhere in the file (shared objects stay shared).
    * ``<integrator>``: accepted and ignored; its type and properties are recorded.

Names: every object keeps its XML ``id`` as ``name``; an object without one is named
``<type>_<k>`` (k counts objects of that kind: shapes, point lights) or, for a BSDF, its
type. An emitting shape's light takes the shape's ``id`` (else the emitter's).
"""

from __future__ import annotations

import math
import os

import numpy as np
import torch

from .camera import Camera
from .lights import AreaLight, PointLight
from .materials import Conductor, Diffuse, Material, RoughConductor, TwoSided
from .mesh_io import load_mesh
from .mitsuba_parse import Properties, XmlNode, parse_xml, substitute_parameters
from .scene import Mesh, Scene

__all__ = ["load_mitsuba", "RECTANGLE_VERTICES", "RECTANGLE_FACES", "CUBE_VERTICES", "CUBE_FACES"]

#: Mitsuba's ``rectangle``: ``[-1, 1]^2`` at ``z = 0``, counter-clockwise seen from ``+z``.
RECTANGLE_VERTICES = ((-1.0, -1.0, 0.0), (1.0, -1.0, 0.0), (1.0, 1.0, 0.0), (-1.0, 1.0, 0.0))
RECTANGLE_FACES = ((0, 1, 2), (2, 3, 0))

#: Mitsuba 3's ``cube`` mesh, vertex for vertex and face for face (outward normals).
CUBE_VERTICES = (
    (1, -1, -1), (1, -1, 1), (-1, -1, 1), (-1, -1, -1),
    (1, 1, -1), (-1, 1, -1), (-1, 1, 1), (1, 1, 1),
    (1, -1, -1), (1, 1, -1), (1, 1, 1), (1, -1, 1),
    (1, -1, 1), (1, 1, 1), (-1, 1, 1), (-1, -1, 1),
    (-1, -1, 1), (-1, 1, 1), (-1, 1, -1), (-1, -1, -1),
    (1, 1, -1), (1, -1, -1), (-1, -1, -1), (-1, 1, -1),
)  # fmt: skip
CUBE_FACES = (
    (0, 1, 2), (3, 0, 2), (4, 5, 6), (7, 4, 6), (8, 9, 10), (11, 8, 10),
    (12, 13, 14), (15, 12, 14), (16, 17, 18), (19, 16, 18), (20, 21, 22), (23, 20, 22),
)  # fmt: skip

_SHAPES = ("obj", "ply", "rectangle", "cube")
_BSDFS = ("diffuse", "roughconductor", "conductor", "twosided")
_FILM_OUTPUT_ONLY = ("file_format", "pixel_format", "component_format", "sample_border", "compensate")
#: Mitsuba's default lens: 50 mm over a 36 x 24 mm frame, as a diagonal field of view.
_FRAME_DIAGONAL_MM = math.hypot(36.0, 24.0)


def load_mitsuba(path, *, dtype: torch.dtype = torch.float32, **params) -> Scene:
    """Load a Mitsuba 3 XML scene as a :class:`~torchvec.scene.Scene`.

    Args:
        path: the ``.xml`` file (str or ``os.PathLike``); mesh ``filename`` s are relative to it.
        dtype: float dtype of every loaded tensor (vertices, colours, alpha, camera vectors);
            float64 for gradcheck. Keyword only, so ``dtype`` cannot be an XML parameter name.
        **params: values for the scene's ``$name`` parameters, overriding its ``<default>`` s
            (numbers, bools, strings, or sequences of numbers for ``"x, y, z"`` values).

    Returns:
        Scene whose meshes (non-emitting shapes) and lights (emitting shapes and point
        lights) are in file order and keep the XML ``id`` as ``name``;
        ``scene.metadata`` holds ``source``, ``version``, ``parameters`` (the final values),
        ``integrator`` and ``sampler`` (``{"type", "id", "properties", "children"}`` or None).

    Raises:
        FileNotFoundError: the XML file or a mesh file does not exist.
        ValueError: malformed XML, or anything outside the supported subset (see the module
            docstring), naming the file, line and element; unreferenced ``params``.

    Example:
        >>> scene = torchvec.load_mitsuba("cornell.xml", light_height=1.9)  # doctest: +SKIP
        >>> ground = next(m for m in scene.meshes if m.name == "ground")  # doctest: +SKIP
        >>> ground.vertices = ground.vertices.detach().requires_grad_()  # doctest: +SKIP
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"path: no such Mitsuba scene file: {path!r}")
    with open(path, encoding="utf-8") as fh:
        text = fh.read()
    root = parse_xml(text, source=path)
    return _SceneBuilder(root, os.path.dirname(os.path.abspath(path)), dtype).build(params)


class _SceneBuilder:
    """One pass over a parsed scene, building torchvec objects (BSDFs shared through ids)."""

    def __init__(self, root: XmlNode, base_dir: str, dtype: torch.dtype):
        self.root, self.base_dir, self.dtype = root, base_dir, dtype
        self.materials: dict[int, Material] = {}
        self.in_progress: set[int] = set()
        self.meshes: list[Mesh] = []
        self.lights: list = []
        self.shape_count = 0
        self.point_count = 0

    def tensor(self, values) -> torch.Tensor:
        return torch.as_tensor(np.asarray(values, dtype=np.float64), dtype=self.dtype)

    # -- scene ----------------------------------------------------------------------

    def build(self, params: dict) -> Scene:
        root = self.root
        if root.tag != "scene":
            raise root.error("the root element must be <scene>")
        root.check_attrs(("version",))
        version = self._version(root)
        parameters = substitute_parameters(root, params)
        self.ids = self._collect_ids(root)
        camera, integrator, sensor_node = None, None, None
        metadata = {"source": root.source, "version": version, "parameters": parameters, "integrator": None, "sampler": None}
        for node in root.children:
            if node.tag == "sensor":
                if sensor_node is not None:
                    raise node.error(f"only one sensor is supported (another one is on line {sensor_node.line})")
                sensor_node = node
                camera, metadata["sampler"] = self.sensor(node)
            elif node.tag == "shape":
                self.shape(node)
            elif node.tag == "bsdf":
                self.bsdf(node)  # a named BSDF for <ref>s; built now so that errors show
            elif node.tag == "emitter":
                self.top_level_emitter(node)
            elif node.tag == "integrator":
                if integrator is not None:
                    raise node.error(f"only one integrator is allowed (another one is on line {integrator.line})")
                integrator = node
                metadata["integrator"] = _record(node)
            else:
                raise node.error("unsupported element (supported in <scene>: sensor, shape, bsdf, emitter, integrator, default)")
        if camera is None:
            raise root.error("the scene has no <sensor>: torchvec needs a perspective camera")
        if not self.meshes:
            raise root.error("the scene has no non-emitting shape: a torchvec.Scene needs at least one mesh")
        return Scene(self.meshes, self.lights, camera=camera, metadata=metadata)

    @staticmethod
    def _version(root: XmlNode) -> str:
        version = root.attrs.get("version")
        if version is None:
            raise root.error("missing attribute 'version' (e.g. version=\"3.0.0\")")
        parts = version.split(".")
        if len(parts) != 3 or not all(p.isdigit() for p in parts):
            raise root.error(f"invalid version {version!r}: expected major.minor.patch")
        if int(parts[0]) < 2:
            raise root.error(f"version {version} uses Mitsuba 0.x names, which are not supported (write version 3.0.0)")
        return version

    @staticmethod
    def _collect_ids(root: XmlNode) -> dict[str, XmlNode]:
        ids: dict[str, XmlNode] = {}

        def visit(node):
            if node.tag != "ref" and "id" in node.attrs:
                key = node.attrs["id"]
                if key in ids:
                    raise node.error(f"id {key!r} is already used on line {ids[key].line}")
                ids[key] = node
            for child in node.children:
                visit(child)

        visit(root)
        return ids

    # -- BSDFs ----------------------------------------------------------------------

    def material_of(self, node: XmlNode) -> Material:
        """The material of a nested ``<bsdf>`` or ``<ref id>`` element."""
        if node.tag == "ref":
            node.check_attrs(("id", "name"))
            if node.children:
                raise node.error("<ref> has no children")
            key = node.attrs.get("id")
            target = self.ids.get(key)
            if target is None:
                raise node.error(f"no element has id {key!r}")
            if target.tag != "bsdf":
                raise node.error(f"id {key!r} (line {target.line}) is a <{target.tag}>, but a <bsdf> is needed here")
            return self.bsdf(target)
        return self.bsdf(node)

    def bsdf(self, node: XmlNode) -> Material:
        key = id(node)
        if key in self.materials:
            return self.materials[key]
        if key in self.in_progress:
            raise node.error("the BSDF refers to itself")
        self.in_progress.add(key)
        try:
            material = self._make_bsdf(node)
        finally:
            self.in_progress.discard(key)
        self.materials[key] = material
        return material

    def _make_bsdf(self, node: XmlNode) -> Material:
        node.check_attrs(("type", "id", "name"))
        kind = node.attrs.get("type")
        if kind not in _BSDFS:
            raise node.error(f"unsupported bsdf type {kind!r} (supported: {', '.join(_BSDFS)})")
        props = Properties(node)
        name = node.attrs.get("id", kind)
        try:
            if kind == "diffuse":
                material = Diffuse(self.tensor(props.rgb("reflectance", [0.5] * 3)), name=name)
            elif kind == "twosided":
                inner = props.take_objects("bsdf", "ref")
                if len(inner) != 1:
                    raise node.error(
                        f"needs exactly one nested BSDF, got {len(inner)} (different front and back BSDFs are not supported)"
                    )
                wrapped = self.material_of(inner[0])
                if isinstance(wrapped, TwoSided):
                    raise inner[0].error("a twosided BSDF cannot wrap another twosided BSDF")
                material = TwoSided(wrapped, name=name)
            else:
                self._conductor_preset(node, props)
                specular = self.tensor(props.rgb("specular_reflectance", [1.0] * 3))
                if kind == "conductor":
                    material = Conductor(specular, name=name)
                else:
                    material = RoughConductor(self._ggx_alpha(node, props), specular, name=name)
        except (TypeError, ValueError) as err:
            if str(err).startswith(node.source):
                raise
            raise node.error(str(err)) from err
        props.finish()
        return material

    @staticmethod
    def _conductor_preset(node: XmlNode, props: Properties) -> None:
        preset = props.string("material", "none")
        if preset != "none":
            raise node.error(
                f"material={preset!r}: only material='none' (Fresnel factor 1, colour from specular_reflectance) is supported"
            )

    def _ggx_alpha(self, node: XmlNode, props: Properties) -> torch.Tensor:
        distribution = props.string("distribution")
        if distribution is None:
            raise node.error("distribution is not given and Mitsuba's default is 'beckmann'; set distribution='ggx'")
        if distribution != "ggx":
            raise node.error(f"distribution={distribution!r}: only 'ggx' is supported (torchvec shades GGX with LTC)")
        props.ignore("sample_visible")  # importance sampling only
        alpha, au, av = props.float("alpha"), props.float("alpha_u"), props.float("alpha_v")
        if au is not None or av is not None:
            if alpha is not None or au is None or av is None or au != av:
                raise node.error("anisotropic roughness (alpha_u != alpha_v) is not supported; give one 'alpha'")
            alpha = au
        return self.tensor(0.1 if alpha is None else alpha)

    # -- shapes ---------------------------------------------------------------------

    def shape(self, node: XmlNode) -> None:
        node.check_attrs(("type", "id", "name"))
        kind = node.attrs.get("type")
        if kind not in _SHAPES:
            raise node.error(f"unsupported shape type {kind!r} (supported: {', '.join(_SHAPES)})")
        props = Properties(node)
        vertices, faces = self._shape_geometry(node, kind, props)
        to_world = props.transform("to_world")
        if to_world is not None:
            vertices = vertices @ to_world[:3, :3].T + to_world[:3, 3]
        if props.boolean("flip_normals", False):
            faces = faces[:, [0, 2, 1]]
        props.ignore("face_normals", "flip_tex_coords")  # shading normals / textures: see module doc
        bsdfs = props.take_objects("bsdf", "ref")
        emitters = props.take_objects("emitter")
        props.finish()
        if len(bsdfs) > 1:
            raise bsdfs[1].error("a shape takes one BSDF")
        if len(emitters) > 1:
            raise emitters[1].error("a shape takes one emitter")
        self.shape_count += 1
        # Mitsuba's default BSDF: 0.5 grey diffuse, but black for an emitter (emit only).
        material = self.material_of(bsdfs[0]) if bsdfs else (None if emitters else Diffuse())
        v, f = self.tensor(vertices), torch.as_tensor(faces, dtype=torch.int64)
        if emitters:
            radiance = self._area_radiance(emitters[0])
            name = node.attrs.get("id", emitters[0].attrs.get("id", f"{kind}_{self.shape_count}"))
            self.lights.append(self._wrap(node, lambda: AreaLight(v, f, radiance, material=material, name=name)))
        else:
            name = node.attrs.get("id", f"{kind}_{self.shape_count}")
            self.meshes.append(self._wrap(node, lambda: Mesh(v, f, material, name=name)))

    def _shape_geometry(self, node: XmlNode, kind: str, props: Properties) -> tuple[np.ndarray, np.ndarray]:
        if kind == "rectangle":
            return np.array(RECTANGLE_VERTICES, dtype=np.float64), np.array(RECTANGLE_FACES, dtype=np.int64)
        if kind == "cube":
            return np.array(CUBE_VERTICES, dtype=np.float64), np.array(CUBE_FACES, dtype=np.int64)
        filename = props.string("filename")
        if filename is None:
            raise node.error("missing property 'filename'")
        full = filename if os.path.isabs(filename) else os.path.join(self.base_dir, filename)
        if not os.path.isfile(full):
            raise FileNotFoundError(f"{node.source}, line {node.line}: {node.describe()}: no such mesh file {full!r}")
        ext = os.path.splitext(full)[1].lower()
        if ext != f".{kind}":
            raise node.error(f"filename {filename!r} does not end in .{kind}")
        try:
            mesh = load_mesh(full, dtype=torch.float64)
        except ValueError as err:
            raise node.error(str(err)) from err
        return mesh.vertices.numpy(), mesh.faces.numpy()

    def _area_radiance(self, node: XmlNode) -> torch.Tensor:
        node.check_attrs(("type", "id", "name"))
        if node.attrs.get("type") != "area":
            raise node.error("only an 'area' emitter can be attached to a shape")
        props = Properties(node)
        radiance = props.rgb("radiance", [1.0] * 3)
        props.ignore("sampling_weight")
        props.finish()
        return self.tensor(radiance)

    def top_level_emitter(self, node: XmlNode) -> None:
        node.check_attrs(("type", "id", "name"))
        kind = node.attrs.get("type")
        if kind == "area":
            raise node.error("an area emitter must be nested inside a <shape>")
        if kind != "point":
            raise node.error(f"unsupported emitter type {kind!r} (supported: area inside a shape, point)")
        props = Properties(node)
        position, to_world = props.point("position"), props.transform("to_world")
        if position is not None and to_world is not None:
            raise node.error("give either 'position' or 'to_world', not both")
        if position is None:
            position = np.zeros(3) if to_world is None else to_world[:3, 3]
        intensity = props.rgb("intensity", [1.0] * 3)
        props.ignore("sampling_weight")
        props.finish()
        self.point_count += 1
        name = node.attrs.get("id", f"point_{self.point_count}")
        self.lights.append(self._wrap(node, lambda: PointLight(self.tensor(position), self.tensor(intensity), name=name)))

    # -- sensor ---------------------------------------------------------------------

    def sensor(self, node: XmlNode):
        node.check_attrs(("type", "id", "name"))
        if node.attrs.get("type") != "perspective":
            raise node.error(f"unsupported sensor type {node.attrs.get('type')!r} (supported: perspective)")
        props = Properties(node)
        fov, focal = props.float("fov"), props.string("focal_length")
        fov_axis = props.string("fov_axis", "x")
        if fov is not None and focal is not None:
            raise node.error("give either 'fov' or 'focal_length', not both")
        if fov is None:
            mm = _millimetres(node, focal or "50mm")
            fov, fov_axis = math.degrees(2.0 * math.atan(_FRAME_DIAGONAL_MM / (2.0 * mm))), "diagonal"
        near, far = props.float("near_clip", 1e-2), props.float("far_clip", 1e4)
        to_world = props.transform("to_world")
        props.ignore("shutter_open", "shutter_close")  # motion blur: torchvec scenes are static
        films = props.take_objects("film")
        samplers = props.take_objects("sampler")
        props.finish()
        if len(films) != 1:
            raise node.error(
                f"needs exactly one <film type='hdrfilm'> (got {len(films)}): Mitsuba's default film has a Gaussian filter"
            )
        if len(samplers) > 1:
            raise samplers[1].error("a sensor takes one sampler")
        width, height = self._film(films[0])
        origin, target, up = _camera_frame(node, np.eye(4) if to_world is None else to_world)
        camera = self._wrap(
            node,
            lambda: Camera(
                self.tensor(origin), self.tensor(target), self.tensor(up),
                fov=fov, fov_axis=fov_axis, width=width, height=height,
                near_clip=near, far_clip=far, name=node.attrs.get("id", "camera"),
            ),
        )  # fmt: skip
        return camera, (_record(samplers[0]) if samplers else None)

    @staticmethod
    def _film(node: XmlNode) -> tuple[int, int]:
        node.check_attrs(("type", "id", "name"))
        if node.attrs.get("type") != "hdrfilm":
            raise node.error(f"unsupported film type {node.attrs.get('type')!r} (supported: hdrfilm)")
        props = Properties(node)
        width, height = props.integer("width", 768), props.integer("height", 576)
        props.ignore(*_FILM_OUTPUT_ONLY)
        filters = props.take_objects("rfilter")
        props.finish()
        if len(filters) != 1:
            raise node.error("needs <rfilter type='box'/>: Mitsuba's default filter is a Gaussian, torchvec integrates a box")
        rfilter = filters[0]
        rfilter.check_attrs(("type", "id", "name"))
        if rfilter.attrs.get("type") != "box":
            raise rfilter.error(
                f"unsupported reconstruction filter {rfilter.attrs.get('type')!r}: torchvec integrates each pixel's box exactly"
            )
        Properties(rfilter).finish()
        for key, value in (("width", width), ("height", height)):
            if value <= 0:
                raise node.error(f"{key} must be positive, got {value}")
        return width, height

    @staticmethod
    def _wrap(node: XmlNode, make):
        """Run a constructor; its TypeError/ValueError becomes a ValueError naming the element."""
        try:
            return make()
        except (TypeError, ValueError) as err:
            raise node.error(str(err)) from err


def _millimetres(node: XmlNode, text: str) -> float:
    body = text.strip()
    body = body[:-2] if body.endswith("mm") else body
    try:
        value = float(body)
    except ValueError as err:
        raise node.error(f"focal_length must be like '50mm', got {text!r}") from err
    if not value > 0 or not math.isfinite(value):
        raise node.error(f"focal_length must be positive, got {text!r}")
    return value


def _camera_frame(node: XmlNode, m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(origin, target, up)`` of a rigid camera-to-world matrix (look-at columns)."""
    if not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0]):
        raise node.error("to_world must be affine (last row 0 0 0 1)")
    r = m[:3, :3]
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-4):
        raise node.error("scale or shear in the camera-to-world transform is not allowed (Mitsuba refuses it too)")
    if np.linalg.det(r) < 0:
        raise node.error("a mirroring camera-to-world transform (det < 0) cannot be represented by torchvec.Camera")
    origin = m[:3, 3]
    return origin, origin + r[:, 2], r[:, 1]


_SIMPLE_PROPERTIES = ("float", "integer", "boolean", "string", "rgb", "spectrum", "point", "vector")


def _record(node: XmlNode) -> dict:
    """``{"type", "id", "properties", "children"}`` of a plugin element, for ``scene.metadata``.

    Properties are kept as the strings of the file; nested elements (sub-integrators,
    transforms) are recorded the same way, not interpreted.
    """
    simple = [c for c in node.children if c.tag in _SIMPLE_PROPERTIES and "name" in c.attrs]
    simple_ids = {id(c) for c in simple}
    return {
        "type": node.attrs.get("type", node.tag),
        "id": node.attrs.get("id"),
        "properties": {c.attrs["name"]: c.attrs.get("value", "") for c in simple},
        "children": [_record(c) for c in node.children if id(c) not in simple_ids],
    }
