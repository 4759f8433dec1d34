"""The direct-lighting Mitsuba fixture used by README.md's example loads and renders.

README.md shows ``load_mitsuba("tests/data/mitsuba/direct.xml")`` followed by a direct
render and a backward pass; this keeps that example true.
"""

from pathlib import Path

import torch

import torchvec

FIXTURE = Path(__file__).parent / "data" / "mitsuba" / "direct.xml"


def test_readme_direct_example_renders_with_ground_gradients():
    scene = torchvec.load_mitsuba(FIXTURE, res=12)
    ground = next(m for m in scene.meshes if m.name == "ground")
    ground.vertices.requires_grad_()
    image = torchvec.render(scene, mode="direct")
    assert image.shape == (12, 12, 3)
    assert torch.isfinite(image).all()
    # The lamp lights the ground under it: radiance of order albedo * L * E / 1, far from 0.
    assert 0.01 < float(image.detach().mean()) < 1.0
    image.mean().backward()
    assert torch.isfinite(ground.vertices.grad).all()
    assert float(ground.vertices.grad.abs().sum()) > 0.0


def test_lamp_is_the_only_light_and_faces_down():
    scene = torchvec.load_mitsuba(FIXTURE)
    assert [light.name for light in scene.lights] == ["lamp"]
    normals = scene.lights[0].face_normals()
    assert bool((normals[:, 1] < 0).all())  # emits toward the ground (-y)
