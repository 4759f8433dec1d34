"""Noise-free soft shadows from area lights and their exact derivative (paper Fig. 1, §5.2).

A diffuse scene (ground, a box, a sphere and a tilted panel) lit by one to three square
area lights is rendered with ``render(mode="direct")``; then the derivative of every pixel
with respect to the first light's height (moving it up, along +y) is computed and both are
saved as PNGs: the image sRGB-encoded, the derivative (summed over R, G, B) in a
blue-white-red diverging map with a symmetric range (blue: the pixel darkens as the light
rises, red: it brightens). Penumbrae widen as the light rises, so shadow edges show both
colours side by side.

The derivative image is one Jacobian-vector product (``torch.autograd.functional.jvp``,
reverse mode twice), so its cost does not grow with the number of scene parameters.

Usage:
    python examples/soft_shadows.py --width 256 --height 256 --lights 2 --out out/soft_shadows
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
import trimesh
from tqdm import tqdm

import torchvec
from figures import image_and_derivative, square_light  # shared by the example scripts

D = torch.float64

# (centre x, y, z, half size, RGB radiance) of up to three lights, facing down (-y).
LIGHTS = [
    ((-0.6, 2.2, 0.4), 0.35, (9.0, 8.5, 8.0)),
    ((1.4, 1.8, -0.6), 0.2, (6.0, 3.0, 1.0)),
    ((0.2, 2.6, -1.4), 0.3, (1.0, 2.5, 6.0)),
]


def mesh_from_trimesh(tm: trimesh.Trimesh, albedo, name: str) -> torchvec.Mesh:
    return torchvec.Mesh(
        torch.tensor(np.asarray(tm.vertices), dtype=D),
        torch.tensor(np.asarray(tm.faces)),
        torchvec.Diffuse(torch.tensor(albedo, dtype=D)),
        name=name,
    )


def build_scene(args) -> torchvec.Scene:
    ground = torchvec.Mesh(
        torch.tensor([[-4.0, 0, -4], [4, 0, -4], [4, 0, 4], [-4, 0, 4]], dtype=D),
        torch.tensor([[0, 2, 1], [0, 3, 2]]),  # front +y
        torchvec.Diffuse(torch.tensor([0.75, 0.75, 0.75], dtype=D)),
        name="ground",
    )
    box = trimesh.creation.box(extents=(0.6, 0.6, 0.6))
    box.apply_transform(trimesh.transformations.rotation_matrix(0.5, (0, 1, 0)))
    box.apply_translation((-0.5, 0.3, -0.2))
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.35)
    sphere.apply_translation((0.6, 0.35, 0.3))
    panel = trimesh.creation.box(extents=(0.9, 0.02, 0.5))
    panel.apply_transform(trimesh.transformations.rotation_matrix(0.6, (1, 0, 0)))
    panel.apply_translation((0.3, 0.75, -0.8))
    meshes = [
        ground,
        mesh_from_trimesh(box, (0.8, 0.3, 0.2), "box"),
        mesh_from_trimesh(sphere, (0.2, 0.5, 0.8), "sphere"),
        mesh_from_trimesh(panel, (0.9, 0.8, 0.4), "panel"),
    ]
    lights = [square_light(c, h, r, f"light{i}") for i, (c, h, r) in enumerate(LIGHTS[: args.lights])]
    cam = torchvec.Camera.look_at(
        torch.tensor(args.origin, dtype=D),
        torch.tensor([0.1, 0.3, -0.2], dtype=D),
        torch.tensor([0.0, 1.0, 0.0], dtype=D),
        fov=args.fov,
        width=args.width,
        height=args.height,
    )
    return torchvec.Scene(meshes, lights, camera=cam, background=torch.full((3,), 0.02, dtype=D))


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--width", type=int, default=256, help="image width in pixels")
    p.add_argument("--height", type=int, default=256, help="image height in pixels")
    p.add_argument("--lights", type=int, default=2, choices=(1, 2, 3), help="number of area lights")
    p.add_argument("--fov", type=float, default=45.0, help="horizontal field of view, degrees")
    p.add_argument("--origin", type=float, nargs=3, default=(0.4, 2.4, 3.6), help="camera position")
    p.add_argument("--tile", type=int, default=16, help="tile size of the visibility engine")
    p.add_argument("--percentile", type=float, default=99.5, help="|derivative| percentile mapped to full colour")
    p.add_argument("--out", default="out/soft_shadows", help="output directory")
    args = p.parse_args(argv)
    if not 0 < args.lights <= len(LIGHTS):
        p.error(f"--lights must be in 1..{len(LIGHTS)}")

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scene = build_scene(args)
    light = scene.lights[0]
    v0 = light.vertices.clone()
    up = torch.tensor([0.0, 1.0, 0.0], dtype=D)

    def image_at(s: torch.Tensor) -> torch.Tensor:
        light.vertices = v0 + s * up
        return torchvec.render(scene, mode="direct", tile=args.tile)

    with tqdm(total=3, desc="soft shadows", unit="step") as bar:
        t_fwd, t_jvp, vmax = image_and_derivative(image_at, out, args.percentile, bar)

    faces = sum(m.num_faces for m in scene.meshes)
    print(f"{faces} triangles, {len(scene.lights)} area lights, {args.width}x{args.height} pixels")
    print(f"image {t_fwd:.2f} s, derivative (jvp) {t_jvp:.2f} s; range +-{vmax:.4g} (sum of RGB per unit of height)")
    print(f"wrote {out / 'image.png'} and {out / 'derivative.png'}")


if __name__ == "__main__":
    main()
