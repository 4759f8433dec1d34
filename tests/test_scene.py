"""Scene model: construction, replaceable attributes, names, mesh loading and input errors."""

from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from torchvec.camera import Camera
from torchvec.mesh_io import load_mesh
from torchvec.scene import Diffuse, Mesh, Scene

D = torch.float64
SPOT = Path(__file__).resolve().parents[1] / "examples" / "data" / "spot.obj"
TRI_V = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
TRI_F = torch.tensor([[0, 1, 2], [1, 3, 2]])


def camera():
    return Camera.look_at(torch.tensor([0.0, 0, 3]), torch.zeros(3), torch.tensor([0.0, 1, 0]), fov=45.0, width=4, height=4)


def test_smoke_names_and_defaults():
    m = Mesh(TRI_V, TRI_F)
    sc = Scene([m], camera=camera())
    assert (m.name, m.material.name, sc.camera.name, sc.name) == ("mesh", "diffuse", "camera", "scene")
    assert m.material.albedo.tolist() == [0.5, 0.5, 0.5]  # Mitsuba's diffuse default
    assert sc.background.tolist() == [0.0, 0.0, 0.0] and sc.lights == ()
    assert m.faces.dtype == torch.int64 and sc.num_faces == 2
    assert Scene(m, camera=camera()).meshes == [m]


def test_tensors_kept_so_gradients_reach_them():
    v0 = TRI_V.to(D)
    offset = torch.zeros(3, dtype=D, requires_grad=True)
    m = Mesh(v0, TRI_F, Diffuse(torch.tensor([0.2, 0.3, 0.4], dtype=D, requires_grad=True)))
    m.vertices = v0 + offset
    m.triangles().sum().backward()
    assert offset.grad.tolist() == [6.0, 6.0, 6.0]
    alb = torch.rand(2, 3, requires_grad=True)
    m.material.albedo = alb
    assert m.material.albedo is alb and m.material.per_face
    assert m.material.face_albedo(2) is alb


def test_triangle_gradients_do_not_change_between_runs():
    # Every vertex shared by many faces, float32, two threads: a gather whose backward adds
    # with atomics across threads (vertices[faces]) sums in a different order each run.
    gen = torch.Generator().manual_seed(0)
    faces = torch.randint(0, 5000, (200_000, 3), generator=gen)
    grad = torch.randn(200_000, 3, 3, generator=gen)
    mesh = Mesh(torch.rand(5000, 3, generator=gen).requires_grad_(), faces, Diffuse((0.5, 0.5, 0.5)))
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        grads = []
        for _ in range(4):
            mesh.vertices.grad = None
            mesh.triangles().backward(grad)
            grads.append(mesh.vertices.grad.clone())
    finally:
        torch.set_num_threads(threads)
    assert all(torch.equal(grads[0], g) for g in grads[1:])
    assert torch.allclose(grads[0], torch.zeros(5000, 3).index_add_(0, faces.reshape(-1), grad.reshape(-1, 3)))


def test_float_dtype_and_face_offsets():
    a = Mesh(TRI_V, TRI_F, name="a")
    b = Mesh(TRI_V[:3], TRI_F[:1], name="b")
    sc = Scene([a, b], camera=camera())
    assert sc.float_dtype() == torch.float32
    assert sc.face_offsets().tolist() == [0, 2, 3]
    b.vertices = TRI_V[:3].to(D)
    assert sc.float_dtype() == torch.float64


def test_per_mesh_albedo_broadcasts():
    m = Mesh(TRI_V, TRI_F, Diffuse([1.0, 0.5, 0.0]))
    assert m.material.face_albedo(2).tolist() == [[1.0, 0.5, 0.0]] * 2


@pytest.mark.parametrize(
    "make,exc,match",
    [
        (lambda: Mesh(TRI_V[:, :2], TRI_F), ValueError, "vertices must have shape"),
        (lambda: Mesh(TRI_V.int(), TRI_F), TypeError, "vertices must be a floating point"),
        (lambda: Mesh(torch.tensor([[0.0, 0, float("nan")]] * 3), TRI_F[:1]), ValueError, "vertices contains NaN"),
        (lambda: Mesh(torch.tensor([[0.0, 0, float("inf")]] * 3), TRI_F[:1]), ValueError, "vertices contains NaN"),
        (lambda: Mesh(TRI_V, TRI_F.float()), TypeError, "faces must be an integer"),
        (lambda: Mesh(TRI_V, TRI_F[:, :2]), ValueError, r"faces must have shape \[F, 3\]"),
        (lambda: Mesh(TRI_V, TRI_F + 2), ValueError, "faces index out of range"),
        (lambda: Mesh(TRI_V, TRI_F - 1), ValueError, "faces index out of range"),
        (lambda: Mesh(TRI_V, torch.zeros(0, 3, dtype=torch.int64)), ValueError, "faces is empty"),
        (lambda: Mesh(torch.zeros(0, 3), torch.zeros(0, 3, dtype=torch.int64)), ValueError, "faces is empty"),
        (lambda: Mesh(TRI_V, TRI_F, material="red"), TypeError, "material must be"),
        (lambda: Mesh(TRI_V, TRI_F, name=""), TypeError, "name"),
        (lambda: Diffuse([1.0, 0.0]), ValueError, r"albedo must have shape \[3\]"),
        (lambda: Diffuse(torch.ones(2, 4)), ValueError, r"albedo must have shape \[\*, 3\]"),
        (lambda: Diffuse([float("nan"), 0, 0]), ValueError, "albedo contains NaN"),
        (lambda: Diffuse("red"), TypeError, "albedo"),
        (lambda: Mesh(TRI_V, TRI_F, Diffuse(torch.ones(3, 3))).validate(), ValueError, "per-face albedo"),
        (lambda: Scene([], camera=camera()), ValueError, "meshes is empty"),
        (lambda: Scene([TRI_V], camera=camera()), TypeError, r"meshes\[0\]"),
        (lambda: Scene([Mesh(TRI_V, TRI_F)], camera="cam"), TypeError, "camera must be"),
        (lambda: Scene([Mesh(TRI_V, TRI_F)], camera=camera(), background=[1.0, 1.0]), ValueError, "background"),
    ],
)
def test_exception(make, exc, match):
    with pytest.raises(exc, match=match):
        make()


def test_replacing_attributes_is_checked():
    m = Mesh(TRI_V, TRI_F)
    with pytest.raises(ValueError, match="vertices has 2 rows"):
        m.vertices = TRI_V[:2]
    with pytest.raises(ValueError, match="faces index out of range"):
        m.faces = torch.tensor([[0, 1, 9]])
    sc = Scene([m], camera=camera())
    with pytest.raises(ValueError, match="background contains NaN"):
        sc.background = torch.tensor([0.0, float("nan"), 0.0])


def test_validate_catches_in_place_edits():
    m = Mesh(TRI_V.clone(), TRI_F, name="edited")
    sc = Scene([m], camera=camera())
    sc.validate()
    m.vertices[0, 0] = float("nan")
    with pytest.raises(ValueError, match="vertices of mesh 'edited' contains NaN"):
        sc.validate()


@pytest.mark.parametrize("ext", ["obj", "ply", "stl", "off"])
def test_load_mesh_formats(tmp_path, ext):
    box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    path = tmp_path / f"box.{ext}"
    box.export(path)
    m = load_mesh(path, Diffuse([0.1, 0.2, 0.3]))
    assert m.name == "box" and m.num_faces == 12 and m.vertices.dtype == torch.float32
    assert m.material.albedo.tolist() == pytest.approx([0.1, 0.2, 0.3])
    lo, hi = m.vertices.min(0).values, m.vertices.max(0).values
    assert np.allclose((hi - lo).numpy(), [1.0, 2.0, 3.0])
    # process=False: faces index the file's vertices as they are
    tri = m.vertices[m.faces].double()
    area = 0.5 * torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], dim=1).norm(dim=1).sum()
    assert float(area) == pytest.approx(2 * (2 + 3 + 6))


def test_load_mesh_spot_keeps_file_order():
    m = load_mesh(SPOT, name="cow", dtype=D)
    assert m.name == "cow" and m.num_faces == 5856 and m.vertices.dtype == D


def test_load_mesh_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="path"):
        load_mesh(tmp_path / "missing.obj")
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing here\n")
    with pytest.raises(ValueError, match="no triangles"):
        load_mesh(empty)
