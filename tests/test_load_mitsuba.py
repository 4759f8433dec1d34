"""``torchvec.load_mitsuba``: transforms against hand-computed matrices, geometry / winding /
camera / materials / lights against Mitsuba 3 itself loading the same file, ``$param``
defaults and overrides, ``ref``/``id`` resolution, names, and errors that name the line."""

import math
from pathlib import Path

import numpy as np
import pytest
import torch

import torchvec
from torchvec.mitsuba_xml import CUBE_FACES, CUBE_VERTICES, RECTANGLE_FACES, RECTANGLE_VERTICES

DATA = Path(__file__).resolve().parent / "data" / "mitsuba"
SCENE = DATA / "scene.xml"
D = torch.float64

SENSOR = """<sensor type="perspective"><float name="fov" value="45"/>
<film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="6"/><rfilter type="box"/></film></sensor>"""


def write(tmp_path, body, *, sensor=True, name="s.xml"):
    """A scene file: line 1 is <scene>, the body starts on line 2, the sensor comes last."""
    text = '<scene version="3.0.0">\n' + body + ("\n" + SENSOR if sensor else "") + "\n</scene>\n"
    path = tmp_path / name
    path.write_text(text)
    return path


def cube_with(tmp_path, transform_xml):
    path = write(tmp_path, f'<shape type="cube" id="c"><transform name="to_world">{transform_xml}</transform></shape>')
    return torchvec.load_mitsuba(path, dtype=D).meshes[0].vertices.numpy()


def apply(m, points):
    return np.asarray(points, dtype=np.float64) @ m[:3, :3].T + m[:3, 3]


# -- transforms against hand-computed matrices ------------------------------------------

C90 = (1.0, 0.0)  # cos, sin of 90 degrees

TRANSFORMS = [
    ('<translate x="1" y="-2"/>', [[1, 0, 0, 1], [0, 1, 0, -2], [0, 0, 1, 0], [0, 0, 0, 1]]),
    ('<translate value="1, 2, 3"/>', [[1, 0, 0, 1], [0, 1, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1]]),
    ('<scale value="2"/>', np.diag([2, 2, 2, 1])),
    ('<scale value="1 2 3"/>', np.diag([1, 2, 3, 1])),
    ('<scale y="-0.5"/>', np.diag([1, -0.5, 1, 1])),
    # right-handed: +90 about x takes +y to +z
    ('<rotate x="1" angle="90"/>', [[1, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]]),
    ('<rotate value="0, 0, 2" angle="90"/>', [[0, -1, 0, 0], [1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
    ('<rotate y="1" angle="180"/>', np.diag([-1, 1, -1, 1])),
    # 120 degrees about (1,1,1) cycles the axes x -> y -> z -> x
    ('<rotate x="1" y="1" z="1" angle="120"/>', [[0, 0, 1, 0], [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 1]]),
    ('<matrix value="1 2 3 4  5 6 7 8  9 10 11 12  0 0 0 1"/>', [[1, 2, 3, 4], [5, 6, 7, 8], [9, 10, 11, 12], [0, 0, 0, 1]]),
    # later operations apply after earlier ones: translate, then rotate 90 about z
    ('<translate x="1"/><rotate z="1" angle="90"/>', [[0, -1, 0, 0], [1, 0, 0, 1], [0, 0, 1, 0], [0, 0, 0, 1]]),
    ('<rotate z="1" angle="90"/><translate x="1"/>', [[0, -1, 0, 1], [1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
    ('<scale x="2"/><translate z="3"/><scale value="0.5"/>', [[1, 0, 0, 0], [0, 0.5, 0, 0], [0, 0, 0.5, 1.5], [0, 0, 0, 1]]),
    # look_at: columns left = up x forward, true up, forward, origin
    ('<lookat origin="1, 2, 3" target="1, 2, 5" up="0, 1, 0"/>', [[1, 0, 0, 1], [0, 1, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1]]),
    ('<lookat origin="0, 0, 0" target="-4, 0, 0" up="0, 0, 1"/>', [[0, 0, -1, 0], [-1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 1]]),
    # without up, Mitsuba takes coordinate_system(forward)[0]: (1, 0, 0) for forward +z
    ('<lookat origin="0, 0, 0" target="0, 0, 1"/>', [[0, 1, 0, 0], [-1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
]


@pytest.mark.parametrize("xml,matrix", TRANSFORMS)
def test_transform_matches_hand_computed_matrix(tmp_path, xml, matrix):
    got = cube_with(tmp_path, xml)
    assert np.allclose(got, apply(np.asarray(matrix, dtype=np.float64), CUBE_VERTICES), atol=1e-12)


def test_canonical_shapes_and_winding():
    rect = np.asarray(RECTANGLE_VERTICES)[np.asarray(RECTANGLE_FACES)]
    n = np.cross(rect[:, 1] - rect[:, 0], rect[:, 2] - rect[:, 0])
    assert np.allclose(n, [[0, 0, 4], [0, 0, 4]])  # front +z, area 4
    cube = np.asarray(CUBE_VERTICES, dtype=np.float64)[np.asarray(CUBE_FACES)]
    n = np.cross(cube[:, 1] - cube[:, 0], cube[:, 2] - cube[:, 0])
    centroid = cube.mean(1)
    assert (np.einsum("ij,ij->i", n, centroid) > 0).all()  # outward
    assert np.allclose(np.abs(n).sum(1), 4.0) and np.allclose(np.abs(centroid).max(1), 2 / 3 + 1 / 3)


def test_flip_normals_reverses_winding(tmp_path):
    path = write(tmp_path, '<shape type="rectangle"><boolean name="flip_normals" value="true"/></shape>')
    mesh = torchvec.load_mitsuba(path).meshes[0]
    assert (mesh.face_normals()[:, 2] < 0).all()


# -- the fixture scene, read by torchvec -----------------------------------------------


def test_fixture_scene_objects_names_and_values():
    scene = torchvec.load_mitsuba(SCENE, dtype=D)
    assert [m.name for m in scene.meshes] == ["ground", "box", "tetra", "panel"]
    assert [light.name for light in scene.lights] == ["lamp", "bulb"]
    ground = next(m for m in scene.meshes if m.name == "ground")
    assert isinstance(ground.material, torchvec.Diffuse) and ground.material.name == "grey"
    assert ground.material.albedo.tolist() == pytest.approx([0.4, 0.5, 0.6])
    box = scene.meshes[1].material
    assert isinstance(box, torchvec.TwoSided) and box.name == "metal"
    assert isinstance(box.material, torchvec.RoughConductor) and float(box.material.alpha) == 0.25
    assert box.material.specular_reflectance.tolist() == pytest.approx([0.9, 0.7, 0.3])
    assert isinstance(scene.meshes[2].material, torchvec.Conductor)
    assert scene.meshes[2].material.specular_reflectance.tolist() == pytest.approx([0.8] * 3)
    assert scene.meshes[3].material.albedo.tolist() == pytest.approx([0.7] * 3)
    lamp, bulb = scene.lights
    assert isinstance(lamp, torchvec.AreaLight) and lamp.radiance.tolist() == [8.0, 7.0, 6.0]
    assert lamp.material is None  # Mitsuba gives an emitter without BSDF a black one
    assert isinstance(bulb, torchvec.PointLight) and bulb.position.tolist() == [-1.0, 2.0, 1.0]
    assert bulb.intensity.tolist() == [3.0, 3.0, 2.0]
    cam = scene.camera
    assert (cam.name, cam.width, cam.height, cam.fov_axis, float(cam.fov)) == ("cam", 48, 32, "y", 40.0)
    assert (cam.near_clip, cam.far_clip) == (0.05, 50.0)
    assert scene.metadata["integrator"]["type"] == "direct"
    assert scene.metadata["integrator"]["properties"] == {"emitter_samples": "4"}
    assert scene.metadata["sampler"]["properties"] == {"sample_count": "16"}
    assert scene.metadata["parameters"] == {"light_height": "1.5", "res": "48", "roughness": "0.25"}
    assert all(t.dtype == D for m in scene.meshes for t in m.tensors())


def test_fixture_scene_renders_and_differentiates():
    scene = torchvec.load_mitsuba(SCENE, dtype=D)
    ground = next(m for m in scene.meshes if m.name == "ground")
    ground.vertices = ground.vertices.detach().requires_grad_()
    image = torchvec.render(scene)
    assert image.shape == (32, 48, 3) and image.dtype == D
    image.sum().backward()
    assert ground.vertices.grad is not None and torch.isfinite(ground.vertices.grad).all()
    assert ground.vertices.grad.abs().sum() > 0


def test_obj_and_ply_geometry(tmp_path):
    scene = torchvec.load_mitsuba(SCENE, dtype=D)
    tetra = scene.meshes[2]
    # matrix: scale 0.5 then translate (0.6, 0.1, -0.3)
    assert np.allclose(tetra.vertices.numpy(), np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]) * 0.5 + [0.6, 0.1, -0.3])
    panel = scene.meshes[3]
    assert (panel.face_normals()[:, 2] < 0).all()  # quad.ply faces +z, flip_normals
    assert float(panel.vertices[:, 2].min()) == pytest.approx(-0.7)


# -- $param defaults and overrides ------------------------------------------------------


def test_parameter_defaults_and_overrides():
    base = torchvec.load_mitsuba(SCENE)
    moved = torchvec.load_mitsuba(SCENE, light_height=2.5, res=20, roughness=0.5)
    dy = (moved.lights[0].vertices - base.lights[0].vertices).numpy()
    assert np.allclose(dy, [[0.0, 1.0, 0.0]] * 4)
    assert moved.camera.width == 20 and float(moved.meshes[1].material.material.alpha) == 0.5
    assert moved.metadata["parameters"]["light_height"] == "2.5"


def test_parameter_errors(tmp_path):
    with pytest.raises(ValueError, match=r"parameter\(s\) \['lamp_height'\] are not referenced"):
        torchvec.load_mitsuba(SCENE, lamp_height=3.0)
    path = write(tmp_path, '<shape type="cube"><transform name="to_world"><scale value="$size"/></transform></shape>')
    with pytest.raises(ValueError, match=r"line 2: <scale>: attribute 'value' references \$size, which has no value"):
        torchvec.load_mitsuba(path)
    assert torchvec.load_mitsuba(path, size=2.0).meshes[0].vertices.abs().max() == 2.0
    assert torchvec.load_mitsuba(path, size=(1, 2, 3)).meshes[0].vertices[:, 2].abs().max() == 3.0
    assert torchvec.load_mitsuba(path, size=torch.tensor(0.5)).meshes[0].vertices.abs().max() == 0.5


# -- ref / id ---------------------------------------------------------------------------


def test_refs_share_objects_and_resolve_forward(tmp_path):
    body = """<shape type="cube" id="a"><ref id="paint"/></shape>
<shape type="rectangle" id="b"><ref id="paint"/></shape>
<bsdf type="twosided" id="two"><ref id="paint"/></bsdf>
<shape type="cube" id="c"><ref id="two"/></shape>
<bsdf type="diffuse" id="paint"><rgb name="reflectance" value="0.1, 0.2, 0.3"/></bsdf>"""
    scene = torchvec.load_mitsuba(write(tmp_path, body))
    a, b, c = scene.meshes
    assert a.material is b.material and a.material.name == "paint"
    assert isinstance(c.material, torchvec.TwoSided) and c.material.material is a.material


def test_default_names(tmp_path):
    body = """<shape type="cube"/><shape type="rectangle"><emitter type="area" id="glow"/></shape>
<shape type="rectangle"><emitter type="area"/></shape><emitter type="point"/>"""
    scene = torchvec.load_mitsuba(write(tmp_path, body))
    assert [m.name for m in scene.meshes] == ["cube_1"]
    assert [light.name for light in scene.lights] == ["glow", "rectangle_3", "point_1"]
    assert scene.meshes[0].material.name == "diffuse" and scene.camera.name == "camera"


def test_accepted_variants(tmp_path):
    body = """<shape type="rectangle" id="lit"><bsdf type="diffuse" id="paint"/><emitter type="area">
  <spectrum name="radiance" value="2.5"/></emitter></shape>
<shape type="cube"><bsdf type="roughconductor"><string name="distribution" value="ggx"/>
  <float name="alpha_u" value="0.3"/><float name="alpha_v" value="0.3"/><boolean name="sample_visible" value="false"/></bsdf></shape>
<shape type="cube"><bsdf type="diffuse"><spectrum name="reflectance" value="0.25"/></bsdf></shape>
<emitter type="point" id="p"><transform name="to_world"><translate x="1" y="2" z="3"/></transform>
  <float name="intensity" value="7"/><float name="sampling_weight" value="2"/></emitter>
<integrator type="aov"><string name="aovs" value="a:albedo"/><integrator type="path" name="inner"/></integrator>"""
    scene = torchvec.load_mitsuba(write(tmp_path, body))
    lit = scene.lights[0]
    assert lit.material.name == "paint" and lit.radiance.tolist() == [2.5] * 3  # an emitter's own BSDF is kept
    assert float(scene.meshes[0].material.alpha) == pytest.approx(0.3)
    assert scene.meshes[1].material.albedo.tolist() == [0.25] * 3
    assert scene.lights[1].position.tolist() == [1.0, 2.0, 3.0] and scene.lights[1].intensity.tolist() == [7.0] * 3
    rec = scene.metadata["integrator"]
    assert rec["type"] == "aov" and rec["properties"] == {"aovs": "a:albedo"} and rec["children"][0]["type"] == "path"


# -- errors name the element and its line ------------------------------------------------

ERRORS = [
    ('<shape type="sphere"/>', r"line 2: <shape type='sphere'>: unsupported shape type 'sphere'"),
    ('<shape type="cube">\n<bsdf type="plastic"/></shape>', r"line 3: <bsdf type='plastic'>: unsupported bsdf type"),
    (
        '<shape type="cube"><bsdf type="diffuse">\n<texture type="bitmap" name="reflectance"/></bsdf></shape>',
        r"line 3: <texture type='bitmap' name='reflectance'>: textured 'reflectance' is not supported",
    ),
    (
        '<shape type="cube"><bsdf type="roughconductor">\n<string name="distribution" value="beckmann"/></bsdf></shape>',
        r"line 2: <bsdf type='roughconductor'>: distribution='beckmann': only 'ggx'",
    ),
    ('<shape type="cube"><bsdf type="roughconductor"/></shape>', r"line 2: .*Mitsuba's default is 'beckmann'"),
    (
        '<shape type="cube"><bsdf type="conductor"><string name="material" value="Au"/></bsdf></shape>',
        r"line 2: <bsdf type='conductor'>: material='Au': only material='none'",
    ),
    (
        '<shape type="cube"><bsdf type="roughconductor"><string name="distribution" value="ggx"/>\n'
        '<float name="alpha" value="1.5"/></bsdf></shape>',
        r"line 2: <bsdf type='roughconductor'>: alpha must lie in \(0, 1\]",
    ),
    (
        '<shape type="cube"><bsdf type="roughconductor"><string name="distribution" value="ggx"/>\n'
        '<float name="alpha_u" value="0.1"/><float name="alpha_v" value="0.3"/></bsdf></shape>',
        r"line 2: .*anisotropic roughness",
    ),
    ('<shape type="cube"><bsdf type="diffuse">\n<float name="roughness" value="1"/></bsdf></shape>', r"line 3: <float name='roughness'>: unsupported property 'roughness'"),
    ('<shape type="cube"><bsdf type="twosided">\n<bsdf type="diffuse"/><bsdf type="diffuse"/></bsdf></shape>', r"line 2: .*exactly one nested BSDF, got 2"),
    ('<bsdf type="twosided" id="t"><ref id="t"/></bsdf>', r"line 2: <bsdf type='twosided' id='t'>: the BSDF refers to itself"),
    ('<bsdf type="twosided" id="t"><bsdf type="twosided">\n<bsdf type="diffuse"/></bsdf></bsdf>', r"line 2: .*cannot wrap another twosided"),
    ('<shape type="cube">\n<ref id="nothing"/></shape>', r"line 3: <ref id='nothing'>: no element has id 'nothing'"),
    ('<shape type="cube" id="x"/>\n<shape type="cube"><ref id="x"/></shape>', r"line 3: .*is a <shape>, but a <bsdf> is needed"),
    ('<shape type="cube" id="x"/>\n<shape type="cube" id="x"/>', r"line 3: .*id 'x' is already used on line 2"),
    ('<emitter type="area"/>', r"line 2: <emitter type='area'>: an area emitter must be nested"),
    ('<emitter type="constant"/>', r"line 2: <emitter type='constant'>: unsupported emitter type"),
    ('<shape type="cube"><emitter type="point"/></shape>', r"line 2: <emitter type='point'>: only an 'area' emitter"),
    ('<shape type="cube"><emitter type="area">\n<texture type="bitmap" name="radiance"/></emitter></shape>', r"line 3: .*textured 'radiance'"),
    ('<shape type="cube"><emitter type="area"><spectrum name="radiance" value="400:1, 700:2"/></emitter></shape>', r"line 2: .*wavelength-dependent"),
    ('<shape type="cube"><transform name="to_world">\n<skew value="1"/></transform></shape>', r"line 3: <skew>: unsupported transform operation"),
    ('<shape type="cube"><transform name="to_world">\n<matrix value="1 0 0 1 0 1 0"/></transform></shape>', r"line 3: <matrix>: value must hold 16 numbers"),
    ('<shape type="cube"><transform name="to_world">\n<rotate x="1"/></transform></shape>', r"line 3: <rotate>: missing attribute 'angle'"),
    ('<shape type="cube"><transform name="to_world">\n<translate x="one"/></transform></shape>', r"line 3: <translate>: x: cannot read numbers"),
    ('<shape type="obj"/>', r"line 2: <shape type='obj'>: missing property 'filename'"),
    ('<shape type="cube">\n<float name="radius" value="2"/></shape>', r"line 3: <float name='radius'>: unsupported property 'radius'"),
    ('<shape type="cube"><boolean name="flip_normals" value="yes"/></shape>', r"line 2: .*flip_normals must be 'true' or 'false'"),
    ('<texture type="checkerboard" id="t"/>', r"line 2: <texture type='checkerboard' id='t'>: unsupported element"),
    ('<medium type="homogeneous"/>', r"line 2: <medium type='homogeneous'>: unsupported element"),
    ('<integrator type="path"/>\n<integrator type="direct"/>', r"line 3: .*only one integrator"),
    ('<shape type="cube" foo="1"/>', r"line 2: .*unsupported attribute\(s\) \['foo'\]"),
    ('<shape type="cube"><rgb name="x" value="1, 2"/></shape>', r"line 2: .*unsupported property 'x'"),
    ('<shape type="cube">\n<emitter type="area"><rgb name="radiance" value="1, 2"/></emitter></shape>', r"line 3: .*radiance must hold 1 or 3 numbers"),
    ('<shape type="cube"><default name="a" value="1"/></shape>', r"line 2: <default name='a'>: <default> is only allowed directly"),
    ('<shape type="cube"', r"line 3: malformed XML: not well-formed"),
]


@pytest.mark.parametrize("body,match", ERRORS)
def test_errors_name_element_and_line(tmp_path, body, match):
    with pytest.raises(ValueError, match=match):
        torchvec.load_mitsuba(write(tmp_path, body))


SENSOR_ERRORS = [
    ('<sensor type="orthographic"/>', r"line 2: <sensor type='orthographic'>: unsupported sensor type"),
    ('<sensor type="perspective"><float name="fov" value="30"/></sensor>', r"line 2: .*exactly one <film"),
    (
        '<sensor type="perspective"><film type="hdrfilm"/></sensor>',
        r"line 2: <film type='hdrfilm'>: needs <rfilter type='box'/>: Mitsuba's default filter is a Gaussian",
    ),
    (
        '<sensor type="perspective"><film type="hdrfilm">\n<rfilter type="gaussian"/></film></sensor>',
        r"line 3: <rfilter type='gaussian'>: unsupported reconstruction filter",
    ),
    ('<sensor type="perspective"><film type="specfilm"/></sensor>', r"line 2: <film type='specfilm'>: unsupported film"),
    (
        '<sensor type="perspective"><film type="hdrfilm"><rfilter type="box"/>\n<integer name="crop_width" value="4"/></film></sensor>',
        r"line 3: .*unsupported property 'crop_width'",
    ),
    (
        '<sensor type="perspective"><transform name="to_world"><scale value="2"/></transform>'
        '<film type="hdrfilm"><rfilter type="box"/></film></sensor>',
        r"line 2: .*scale or shear in the camera-to-world transform",
    ),
    (
        '<sensor type="perspective"><transform name="to_world"><scale x="-1"/></transform>'
        '<film type="hdrfilm"><rfilter type="box"/></film></sensor>',
        r"line 2: .*mirroring camera-to-world",
    ),
    (
        '<sensor type="perspective"><float name="fov" value="190"/><film type="hdrfilm"><rfilter type="box"/></film></sensor>',
        r"line 2: <sensor type='perspective'>: fov must give a field of view",
    ),
    (
        '<sensor type="perspective"><float name="principal_point_offset_x" value="0.1"/>'
        '<film type="hdrfilm"><rfilter type="box"/></film></sensor>',
        r"line 2: .*unsupported property 'principal_point_offset_x'",
    ),
    (
        '<sensor type="perspective"><float name="fov" value="30"/><string name="focal_length" value="20mm"/>'
        '<film type="hdrfilm"><rfilter type="box"/></film></sensor>',
        r"line 2: .*either 'fov' or 'focal_length'",
    ),
]


@pytest.mark.parametrize("sensor,match", SENSOR_ERRORS)
def test_sensor_errors(tmp_path, sensor, match):
    with pytest.raises(ValueError, match=match):
        torchvec.load_mitsuba(write(tmp_path, sensor + '\n<shape type="cube"/>', sensor=False))


def test_scene_level_errors(tmp_path):
    for text, match in [
        ('<scene><shape type="cube"/></scene>', r"line 1: <scene>: missing attribute 'version'"),
        ('<scene version="3.0"/>', r"invalid version '3.0'"),
        ('<scene version="0.6.0"/>', r"Mitsuba 0.x names"),
        ('<shape type="cube"/>', r"the root element must be <scene>"),
    ]:
        path = tmp_path / "bad.xml"
        path.write_text(text)
        with pytest.raises(ValueError, match=match):
            torchvec.load_mitsuba(path)
    with pytest.raises(ValueError, match=r"line 1: <scene>: the scene has no <sensor>"):
        torchvec.load_mitsuba(write(tmp_path, '<shape type="cube"/>', sensor=False))
    with pytest.raises(ValueError, match=r"no non-emitting shape"):
        torchvec.load_mitsuba(write(tmp_path, '<shape type="cube"><emitter type="area"/></shape>'))
    with pytest.raises(ValueError, match=r"line 4: .*only one sensor .*line 2"):
        torchvec.load_mitsuba(write(tmp_path, SENSOR.replace("\n", " ") + '\n<shape type="cube"/>'))
    with pytest.raises(FileNotFoundError, match="path"):
        torchvec.load_mitsuba(tmp_path / "missing.xml")
    with pytest.raises(FileNotFoundError, match=r"line 2: <shape type='obj'>: no such mesh file"):
        torchvec.load_mitsuba(write(tmp_path, '<shape type="obj"><string name="filename" value="nope.obj"/></shape>'))


def test_focal_length_default_is_mitsubas_50mm(tmp_path):
    sensor = '<sensor type="perspective"><film type="hdrfilm"><rfilter type="box"/></film></sensor>'
    cam = torchvec.load_mitsuba(write(tmp_path, sensor + '<shape type="cube"/>', sensor=False)).camera
    assert (cam.width, cam.height, cam.fov_axis) == (768, 576, "diagonal")
    # 50 mm over a 36 x 24 mm frame: diagonal half-tangent 43.27 / 100
    assert float(cam.fov) == pytest.approx(math.degrees(2 * math.atan(math.hypot(36, 24) / 100)))


# -- against Mitsuba 3 itself --------------------------------------------------------------


@pytest.fixture(scope="module")
def mitsuba_scene():
    mi = pytest.importorskip("mitsuba")
    mi.set_variant("scalar_rgb")
    return mi, mi.load_file(str(SCENE))


def _front_hits(mi, mscene, obj, h=1e-2):
    """For each of our faces: does a ray toward its centroid from the front hit that object in
    Mitsuba at distance h, with Mitsuba's normal equal to our front normal?"""
    tris = obj.triangles().detach().double().numpy()
    n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    out = []
    for c, normal in zip(tris.mean(1), n):
        si = mscene.ray_intersect(mi.Ray3f(mi.Point3f(*(c + h * normal)), mi.Vector3f(*(-normal))))
        ok = bool(si.is_valid()) and si.shape.id() == obj.name
        out.append(ok and abs(si.t - h) < 1e-5 and float(np.dot(np.array(si.n), normal)) > 1 - 1e-5)
    return out


def test_geometry_and_winding_match_mitsuba(mitsuba_scene):
    mi, mscene = mitsuba_scene
    scene = torchvec.load_mitsuba(SCENE, dtype=D)
    shapes = {s.id(): s for s in mscene.shapes()}
    for obj in [*scene.meshes, scene.lights[0]]:
        assert all(_front_hits(mi, mscene, obj)), obj.name
        area = 0.5 * float(obj.face_normals().norm(dim=1).sum())
        assert area == pytest.approx(shapes[obj.name].surface_area(), rel=1e-5), obj.name
        params = mi.traverse(shapes[obj.name])
        if "vertex_positions" in params:  # meshes: the same triangles, vertex for vertex
            faces = np.array(params["faces"]).reshape(-1, 3)
            if obj.name == "panel":  # flip_normals: Mitsuba flips its normals, torchvec the winding
                faces = faces[:, [0, 2, 1]]
            mv = np.array(params["vertex_positions"]).reshape(-1, 3)[faces]
            ours = obj.triangles().numpy()
            assert mv.shape == ours.shape and np.allclose(mv, ours, atol=1e-5), obj.name


def test_flip_normals_and_mirror_transform_match_mitsuba(tmp_path):
    mi = pytest.importorskip("mitsuba")
    mi.set_variant("scalar_rgb")
    body = """<shape type="rectangle" id="r1"><boolean name="flip_normals" value="true"/>
  <transform name="to_world"><translate z="-3"/></transform></shape>
<shape type="rectangle" id="r2"><transform name="to_world"><scale x="-1"/><translate z="3"/></transform></shape>
<shape type="cube" id="c1"><boolean name="flip_normals" value="true"/><transform name="to_world"><translate x="5"/></transform></shape>
<shape type="cube" id="c2"><transform name="to_world"><scale y="-1"/><translate x="-5"/></transform></shape>"""
    path = write(tmp_path, body)
    mscene = mi.load_file(str(path))
    for obj in torchvec.load_mitsuba(path, dtype=D).meshes:
        assert all(_front_hits(mi, mscene, obj)), obj.name


def test_camera_matches_mitsuba(mitsuba_scene):
    mi, mscene = mitsuba_scene
    cam = torchvec.load_mitsuba(SCENE, dtype=D).camera
    sensor = mscene.sensors()[0]
    assert np.allclose(np.array(sensor.world_transform().matrix), cam.to_world().numpy(), atol=1e-6)
    params = mi.traverse(sensor)
    assert float(cam.x_fov()) == pytest.approx(params["x_fov"], rel=1e-6)
    assert (params["near_clip"], params["far_clip"]) == pytest.approx((cam.near_clip, cam.far_clip))
    assert list(params["film.size"]) == [cam.width, cam.height]
    # A world point projected by torchvec lies on Mitsuba's ray through that film position.
    rng = np.random.default_rng(0)
    for _ in range(5):
        uv = rng.uniform(0.05, 0.95, 2)
        ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(*uv), mi.Point2f(0.5, 0.5))
        point = np.array(ray.o) + 3.0 * np.array(ray.d)
        pix = cam.ndc_to_pixel(cam.project(torch.tensor(point)[None])[:, :2])[0].numpy()
        assert np.allclose(pix / [cam.width, cam.height], uv, atol=1e-5)


@pytest.mark.parametrize(
    "sensor_xml",
    [
        '<string name="focal_length" value="35mm"/>',
        "",
        '<float name="fov" value="30"/><string name="fov_axis" value="diagonal"/>',
        '<float name="fov" value="30"/><string name="fov_axis" value="smaller"/>',
    ],
)
def test_fov_and_default_up_match_mitsuba(tmp_path, sensor_xml):
    mi = pytest.importorskip("mitsuba")
    mi.set_variant("scalar_rgb")
    sensor = f"""<sensor type="perspective">{sensor_xml}
  <transform name="to_world"><lookat origin="1, 2, 3" target="0.5, -1, 2"/></transform>
  <film type="hdrfilm"><integer name="width" value="30"/><integer name="height" value="50"/><rfilter type="box"/></film></sensor>"""
    path = write(tmp_path, sensor + '<shape type="cube"/>', sensor=False)
    msensor = mi.load_file(str(path)).sensors()[0]
    cam = torchvec.load_mitsuba(path, dtype=D).camera
    assert float(cam.x_fov()) == pytest.approx(mi.traverse(msensor)["x_fov"], rel=1e-5)
    assert np.allclose(np.array(msensor.world_transform().matrix), cam.to_world().numpy(), atol=1e-5)


def _rgb3(value):
    """A Mitsuba colour or uniform value as three floats."""
    try:
        values = [float(v) for v in value]
    except TypeError:
        values = [float(value)]
    return values * 3 if len(values) == 1 else values


def test_materials_and_lights_match_mitsuba(mitsuba_scene):
    mi, mscene = mitsuba_scene
    scene = torchvec.load_mitsuba(SCENE, dtype=D)
    shapes = {s.id(): mi.traverse(s) for s in mscene.shapes()}
    assert scene.meshes[0].material.albedo.tolist() == pytest.approx(list(shapes["ground"]["bsdf.reflectance.value"]))
    rc = scene.meshes[1].material.material
    assert float(rc.alpha) == pytest.approx(shapes["box"]["bsdf.brdf_0.alpha.value"])
    assert rc.specular_reflectance.tolist() == pytest.approx(list(shapes["box"]["bsdf.brdf_0.specular_reflectance.value"]))
    tetra = scene.meshes[2].material
    assert tetra.specular_reflectance.tolist() == pytest.approx(_rgb3(shapes["tetra"]["bsdf.specular_reflectance.value"]))
    assert _rgb3(shapes["tetra"]["bsdf.eta.value"]) == [0.0] * 3 and _rgb3(shapes["tetra"]["bsdf.k.value"]) == [1.0] * 3  # "none"
    lamp = scene.lights[0]
    assert lamp.radiance.tolist() == pytest.approx(list(shapes["lamp"]["emitter.radiance.value"]))
    assert _rgb3(shapes["lamp"]["bsdf.reflectance.value"]) == [0.0] * 3  # torchvec: material None
    bulb = mi.traverse(next(e for e in mscene.emitters() if e.id() == "bulb"))
    assert scene.lights[1].position.tolist() == pytest.approx(list(bulb["position"]))
    assert scene.lights[1].intensity.tolist() == pytest.approx(list(bulb["intensity.value"]))
