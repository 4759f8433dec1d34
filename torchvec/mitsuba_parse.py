"""Reading Mitsuba 3 scene XML: a tree that remembers line numbers, ``$param`` substitution,
typed property access that refuses what it does not understand, and ``to_world`` transforms.

``torchvec.mitsuba_xml`` turns the tree into torchvec objects; everything here is about the
file format (Mitsuba 3 documentation, "Scene format"), nothing about rendering. Every error
is a ``ValueError`` that names the file, the line and the element, so a scene that torchvec
cannot represent fails loudly instead of rendering something else.

Convention:
    Transforms are float64 numpy ``[4, 4]`` matrices acting on column vectors. Inside a
    ``<transform>`` each operation is applied *after* the ones above it (Mitsuba's order):
    ``<translate/><rotate/>`` gives ``R @ T``. ``rotate`` angles are degrees, right-handed
    about the axis; ``matrix`` values are row-major; ``lookat`` is ``Transform4f.look_at``.
"""

from __future__ import annotations

import math
import re
import xml.parsers.expat
from dataclasses import dataclass, field

import numpy as np

__all__ = ["XmlNode", "parse_xml", "substitute_parameters", "Properties", "coordinate_system"]

_NUMBER_SPLIT = re.compile(r"[,\s]+")
_PARAM = re.compile(r"\$([A-Za-z_][A-Za-z0-9_]*)")

#: Property tags (children that carry a ``name`` and a value rather than a plugin).
PROPERTY_TAGS = ("float", "integer", "boolean", "string", "rgb", "spectrum", "point", "vector", "transform")


@dataclass
class XmlNode:
    """One XML element: tag, attributes, children and the line it starts on."""

    tag: str
    attrs: dict
    line: int
    children: list = field(default_factory=list)
    source: str = "<string>"

    def describe(self) -> str:
        """``<tag type='x' id='y'>`` for error messages."""
        extra = "".join(f" {k}={self.attrs[k]!r}" for k in ("type", "name", "id") if k in self.attrs)
        return f"<{self.tag}{extra}>"

    def error(self, message: str) -> ValueError:
        """A ValueError naming the file, line and element."""
        return ValueError(f"{self.source}, line {self.line}: {self.describe()}: {message}")

    def check_attrs(self, allowed) -> None:
        """Refuse attributes outside ``allowed``."""
        extra = sorted(set(self.attrs) - set(allowed))
        if extra:
            raise self.error(f"unsupported attribute(s) {extra} (allowed: {sorted(allowed)})")


def parse_xml(text: str, source: str = "<string>") -> XmlNode:
    """Parse XML into :class:`XmlNode` s with line numbers (expat; no DTDs or entities expanded).

    Raises:
        ValueError: malformed XML (with its line), or text content inside an element.
    """
    parser = xml.parsers.expat.ParserCreate()
    stack: list[XmlNode] = []
    root: list[XmlNode] = []

    def start(tag, attrs):
        node = XmlNode(tag, dict(attrs), parser.CurrentLineNumber, source=source)
        (stack[-1].children if stack else root).append(node)
        stack.append(node)

    def end(tag):
        stack.pop()

    def text_data(data):
        if data.strip():
            raise ValueError(f"{source}, line {parser.CurrentLineNumber}: unexpected text {data.strip()[:40]!r} in {stack[-1].describe()}")

    def refuse_entities(*args):
        raise ValueError(f"{source}, line {parser.CurrentLineNumber}: XML entity declarations are not supported")

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    parser.CharacterDataHandler = text_data
    parser.EntityDeclHandler = refuse_entities
    try:
        parser.Parse(text, True)
    except xml.parsers.expat.ExpatError as err:
        raise ValueError(f"{source}, line {err.lineno}: malformed XML: {xml.parsers.expat.ErrorString(err.code)}") from err
    return root[0]


def substitute_parameters(root: XmlNode, params: dict) -> dict[str, str]:
    """Apply ``<default name value>`` and ``$name`` substitution in place (Mitsuba semantics).

    ``params`` (the caller's values, turned into strings) override the defaults. ``<default>``
    elements must be direct children of ``<scene>``; they are removed from the tree.

    Returns:
        The final value (a string) of every declared or given parameter.

    Raises:
        ValueError: a ``$name`` without a value, a malformed ``<default>``, or a caller
            parameter that the scene never references (most likely a typo).
    """
    values = {}
    kept = []
    for child in root.children:
        if child.tag == "default":
            child.check_attrs(("name", "value"))
            if "name" not in child.attrs or "value" not in child.attrs:
                raise child.error("needs both 'name' and 'value'")
            if child.children:
                raise child.error("must be empty")
            values[child.attrs["name"]] = child.attrs["value"]
        else:
            kept.append(child)
    root.children = kept
    declared = set(values)
    for key, value in params.items():
        values[key] = _param_string(value)
    used = set()

    def visit(node: XmlNode) -> None:
        if node.tag == "default":
            raise node.error("<default> is only allowed directly inside <scene>")
        for key, value in node.attrs.items():
            if "$" not in value:
                continue

            def repl(match):
                name = match.group(1)
                if name not in values:
                    raise node.error(f"attribute {key!r} references ${name}, which has no value (no <default> and no parameter)")
                used.add(name)
                return values[name]

            node.attrs[key] = _PARAM.sub(repl, value)
        for child in node.children:
            visit(child)

    visit(root)
    unused = sorted(set(params) - used - declared)
    if unused:
        raise ValueError(f"{root.source}: parameter(s) {unused} are not referenced by the scene (no $name and no <default>)")
    return values


def _param_string(value) -> str:
    if hasattr(value, "tolist"):  # torch tensors and numpy values/arrays
        value = value.tolist()
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return ", ".join(repr(float(v)) for v in value)
    if isinstance(value, float):
        return repr(value)
    return str(value)


def parse_floats(node: XmlNode, text: str, what: str) -> list[float]:
    """Floats separated by commas and/or whitespace; a ValueError naming the node if not."""
    parts = [p for p in _NUMBER_SPLIT.split(text.strip()) if p]
    try:
        out = [float(p) for p in parts]
    except ValueError as err:
        raise node.error(f"{what}: cannot read numbers from {text!r}") from err
    if not all(math.isfinite(v) for v in out):
        raise node.error(f"{what}: values must be finite, got {text!r}")
    return out


def _vector3(node: XmlNode, default: float, attr_names=("x", "y", "z")) -> np.ndarray:
    """``value="x, y, z"`` (1 or 3 numbers) or separate ``x``/``y``/``z`` attributes."""
    if "value" in node.attrs:
        if any(a in node.attrs for a in attr_names):
            raise node.error("give either 'value' or x/y/z, not both")
        v = parse_floats(node, node.attrs["value"], "value")
        if len(v) == 1:
            v = v * 3
        if len(v) != 3:
            raise node.error(f"value must hold 1 or 3 numbers, got {len(v)}")
        return np.array(v, dtype=np.float64)
    return np.array([parse_floats(node, node.attrs.get(a, str(default)), a)[0] for a in attr_names], dtype=np.float64)


def _point_attr(node: XmlNode, key: str, required: bool = True):
    if key not in node.attrs:
        if required:
            raise node.error(f"missing attribute {key!r}")
        return None
    v = parse_floats(node, node.attrs[key], key)
    if len(v) != 3:
        raise node.error(f"{key} must hold 3 numbers, got {len(v)}")
    return np.array(v, dtype=np.float64)


def coordinate_system(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mitsuba/Dr.Jit ``coordinate_system(n)``: two unit vectors completing unit ``n`` to a frame
    (Duff et al. 2017). ``lookat`` without ``up`` uses the first as ``up``."""
    sign = math.copysign(1.0, n[2])
    a = -1.0 / (sign + n[2])
    b = n[0] * n[1] * a
    s = np.array([1.0 + sign * n[0] * n[0] * a, sign * b, -sign * n[0]])
    t = np.array([b, sign + n[1] * n[1] * a, -n[1]])
    return s, t


def look_at_matrix(origin: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Mitsuba's ``Transform4f.look_at``: columns left, up, forward, origin."""
    fwd = target - origin
    if np.linalg.norm(fwd) == 0:
        raise ValueError("origin and target coincide")
    fwd = fwd / np.linalg.norm(fwd)
    left = np.cross(up, fwd)
    if np.linalg.norm(left) <= 1e-12:
        raise ValueError("up is parallel to the view direction")
    left = left / np.linalg.norm(left)
    new_up = np.cross(fwd, left)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = left, new_up, fwd, origin
    return m


def rotation_matrix(axis: np.ndarray, angle_deg: float) -> np.ndarray:
    """Right-handed rotation by ``angle_deg`` about ``axis`` (Rodrigues), ``[4, 4]``."""
    axis = axis / np.linalg.norm(axis)
    c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    x, y, z = axis
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    m = np.eye(4)
    m[:3, :3] = c * np.eye(3) + s * k + (1.0 - c) * np.outer(axis, axis)
    return m


def parse_transform(node: XmlNode) -> np.ndarray:
    """The ``[4, 4]`` matrix of a ``<transform>`` element (see the module's Convention)."""
    node.check_attrs(("name",))
    total = np.eye(4)
    for op in node.children:
        if op.children:
            raise op.error("transform operations have no children")
        if op.tag == "translate":
            op.check_attrs(("x", "y", "z", "value"))
            m = np.eye(4)
            m[:3, 3] = _vector3(op, 0.0)
        elif op.tag == "scale":
            op.check_attrs(("x", "y", "z", "value"))
            m = np.diag(np.append(_vector3(op, 1.0), 1.0))
        elif op.tag == "rotate":
            op.check_attrs(("x", "y", "z", "value", "angle"))
            if "angle" not in op.attrs:
                raise op.error("missing attribute 'angle' (degrees)")
            axis = _vector3(op, 0.0)
            if np.linalg.norm(axis) == 0:
                raise op.error("rotation axis is zero")
            m = rotation_matrix(axis, parse_floats(op, op.attrs["angle"], "angle")[0])
        elif op.tag == "matrix":
            op.check_attrs(("value",))
            v = parse_floats(op, op.attrs.get("value", ""), "value")
            if len(v) != 16:
                raise op.error(f"value must hold 16 numbers (a row-major 4x4 matrix), got {len(v)}")
            m = np.array(v, dtype=np.float64).reshape(4, 4)
        elif op.tag == "lookat":
            op.check_attrs(("origin", "target", "up"))
            origin, target = _point_attr(op, "origin"), _point_attr(op, "target")
            up = _point_attr(op, "up", required=False)
            if up is None or not up.any():
                fwd = target - origin
                if np.linalg.norm(fwd) == 0:
                    raise op.error("origin and target coincide")
                up = coordinate_system(fwd / np.linalg.norm(fwd))[0]
            try:
                m = look_at_matrix(origin, target, up)
            except ValueError as err:
                raise op.error(str(err)) from err
        else:
            raise op.error("unsupported transform operation (supported: translate, rotate, scale, matrix, lookat)")
        total = m @ total
    if not np.isfinite(total).all():
        raise node.error("the transform is not finite")
    return total


class Properties:
    """The named property children of one plugin element, read by type and checked off.

    Every property must be read (or listed as ignored) before :meth:`finish`, which refuses
    the rest: an attribute torchvec does not model is an error, never silently dropped.
    """

    def __init__(self, node: XmlNode):
        self.node = node
        self.props: dict[str, XmlNode] = {}
        self.objects: list[XmlNode] = []
        for child in node.children:
            if child.tag in PROPERTY_TAGS:
                if "name" not in child.attrs:
                    raise child.error("a property needs a 'name' attribute")
                if child.attrs["name"] in self.props:
                    raise child.error(f"property {child.attrs['name']!r} is given twice")
                self.props[child.attrs["name"]] = child
            else:
                self.objects.append(child)
        self._used: set[str] = set()
        self._used_objects: set[int] = set()

    def has(self, name: str) -> bool:
        return name in self.props

    def _take(self, name: str, tags) -> XmlNode | None:
        prop = self.props.get(name)
        if prop is None:
            return None
        self._used.add(name)
        if prop.tag not in tags:
            if prop.tag == "spectrum" or prop.tag == "texture":
                raise prop.error(f"{name} must be a constant ({'/'.join(tags)})")
            raise prop.error(f"{name} must be given as {' or '.join('<' + t + '>' for t in tags)}")
        return prop

    def _value(self, prop: XmlNode, allowed=("name", "value")) -> str:
        prop.check_attrs(allowed)
        if prop.children:
            raise prop.error("a property element has no children")
        if "value" not in prop.attrs:
            raise prop.error("missing attribute 'value'")
        return prop.attrs["value"]

    def float(self, name: str, default=None) -> float | None:
        prop = self._take(name, ("float", "integer"))
        if prop is None:
            return default
        v = parse_floats(prop, self._value(prop), name)
        if len(v) != 1:
            raise prop.error(f"{name} must be one number")
        return v[0]

    def integer(self, name: str, default=None) -> int | None:
        prop = self._take(name, ("integer",))
        if prop is None:
            return default
        text = self._value(prop)
        try:
            return int(text)
        except ValueError as err:
            raise prop.error(f"{name} must be an integer, got {text!r}") from err

    def boolean(self, name: str, default=None) -> bool | None:
        prop = self._take(name, ("boolean",))
        if prop is None:
            return default
        text = self._value(prop).strip().lower()
        if text not in ("true", "false"):
            raise prop.error(f"{name} must be 'true' or 'false', got {text!r}")
        return text == "true"

    def string(self, name: str, default=None) -> str | None:
        prop = self._take(name, ("string",))
        return default if prop is None else self._value(prop)

    def rgb(self, name: str, default=None) -> list[float] | None:
        """A constant colour: ``<rgb>`` (1 or 3 numbers), ``<float>``, or a one-value ``<spectrum>``."""
        if name not in self.props:
            return default
        prop = self._take(name, ("rgb", "float", "integer", "spectrum"))
        v = parse_floats(prop, self._value(prop), name) if prop.tag != "spectrum" else self._spectrum(prop, name)
        if len(v) == 1:
            v = v * 3
        if len(v) != 3:
            raise prop.error(f"{name} must hold 1 or 3 numbers, got {len(v)}")
        return v

    def _spectrum(self, prop: XmlNode, name: str) -> list[float]:
        text = self._value(prop, ("name", "value"))
        if ":" in text:
            raise prop.error(f"{name}: wavelength-dependent spectra are not supported (give an <rgb>)")
        v = parse_floats(prop, text, name)
        if len(v) != 1:
            raise prop.error(f"{name}: only a constant spectrum (one value) is supported")
        return v

    def point(self, name: str, default=None) -> np.ndarray | None:
        prop = self._take(name, ("point", "vector"))
        if prop is None:
            return default
        prop.check_attrs(("name", "x", "y", "z", "value"))
        return _vector3(prop, 0.0)

    def transform(self, name: str) -> np.ndarray | None:
        prop = self._take(name, ("transform",))
        return None if prop is None else parse_transform(prop)

    def ignore(self, *names: str) -> None:
        """Accept these properties without using them (they do not change what torchvec renders)."""
        for name in names:
            if name in self.props:
                self._used.add(name)

    def raw(self) -> dict:
        """All properties as strings (``<transform>`` as ``'<transform>'``), for metadata."""
        return {k: p.attrs.get("value", f"<{p.tag}>") for k, p in self.props.items()}

    def take_objects(self, *tags: str) -> list[XmlNode]:
        """The nested plugin elements with these tags (in order), checked off."""
        out = [obj for obj in self.objects if obj.tag in tags]
        self._used_objects.update(id(obj) for obj in out)
        return out

    def finish(self) -> None:
        """Refuse every property and nested element that was not read."""
        for name, prop in self.props.items():
            if name not in self._used:
                raise prop.error(f"unsupported property {name!r} of {self.node.describe()}")
        for obj in self.objects:
            if id(obj) in self._used_objects:
                continue
            if obj.tag == "texture":
                raise obj.error(f"textured {obj.attrs.get('name', 'parameter')!r} is not supported (give a constant <rgb> or <float>)")
            raise obj.error(f"unsupported element inside {self.node.describe()}")
