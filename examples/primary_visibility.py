"""Anti-aliased primary visibility and its exact derivative (paper §5.1, Fig. 7).

Renders a mesh with random per-face colours, then the derivative of every pixel with
respect to moving the mesh away from the camera, and saves both as PNGs: the image
sRGB-encoded, the derivative (summed over R, G, B) in a blue-white-red diverging map with a
symmetric range: blue where a pixel's value decreases as the mesh moves away, red where it
increases, white where it does not change.

The derivative image is one Jacobian-vector product, computed with reverse mode twice
(``torch.autograd.functional.jvp``), so its cost does not grow with the number of vertices.

Usage:
    python examples/primary_visibility.py --width 512 --height 512 --out out/primary
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from tqdm import tqdm

from figures import _BLUE, _RED, diverging, image_and_derivative, to_srgb8  # noqa: F401  (shared by the examples)

import torchvec  # noqa: F401  (loads the C++ engine)
from torchvec.camera import Camera
from torchvec.mesh_io import load_mesh
from torchvec.render import render
from torchvec.scene import Diffuse, Scene

HERE = Path(__file__).resolve().parent


def build_scene(args) -> tuple[Scene, torch.Tensor]:
    """The mesh (centred, unit radius, random face colours) and a camera looking at it."""
    mesh = load_mesh(args.mesh, dtype=torch.float64)
    v = mesh.vertices
    v = v - 0.5 * (v.min(0).values + v.max(0).values)
    v = v / v.norm(dim=1).max()
    g = torch.Generator().manual_seed(args.seed)
    mesh.vertices = v
    mesh.material = Diffuse(torch.rand(mesh.num_faces, 3, generator=g, dtype=torch.float64), name="random_faces")
    cam = Camera.look_at(
        torch.tensor(args.origin, dtype=torch.float64),
        torch.zeros(3, dtype=torch.float64),
        torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64),
        fov=args.fov,
        width=args.width,
        height=args.height,
    )
    return Scene([mesh], camera=cam, background=torch.full((3,), 0.05, dtype=torch.float64)), v


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--mesh", default=str(HERE / "data" / "spot.obj"), help="mesh file (OBJ, PLY, ...)")
    p.add_argument("--width", type=int, default=256, help="image width in pixels")
    p.add_argument("--height", type=int, default=256, help="image height in pixels")
    p.add_argument("--fov", type=float, default=38.0, help="horizontal field of view, degrees")
    p.add_argument("--origin", type=float, nargs=3, default=(1.9, 0.8, 2.6), help="camera position")
    p.add_argument("--tile", type=int, default=16, help="tile size of the visibility engine")
    p.add_argument("--seed", type=int, default=0, help="seed of the face colours")
    p.add_argument("--percentile", type=float, default=99.5, help="|derivative| percentile mapped to full colour")
    p.add_argument("--out", default="out/primary_visibility", help="output directory")
    args = p.parse_args(argv)

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scene, v0 = build_scene(args)
    cam = scene.camera
    away = (cam.target - cam.origin) / (cam.target - cam.origin).norm()  # from the camera into the scene
    mesh = scene.meshes[0]

    def image_at(s: torch.Tensor) -> torch.Tensor:
        mesh.vertices = v0 + s * away
        return render(scene, tile=args.tile)

    with tqdm(total=3, desc="primary visibility", unit="step") as bar:
        t_fwd, t_jvp, vmax = image_and_derivative(image_at, out, args.percentile, bar)

    print(f"{mesh.name}: {mesh.num_faces} faces, {args.width}x{args.height} pixels")
    print(f"image {t_fwd:.2f} s, derivative (jvp) {t_jvp:.2f} s; derivative range +-{vmax:.4g} (sum of RGB per unit distance)")
    print(f"wrote {out / 'image.png'} and {out / 'derivative.png'}")


if __name__ == "__main__":
    main()
