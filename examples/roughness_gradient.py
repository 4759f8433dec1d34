"""A glossy cow under area lights and the exact derivative of the image w.r.t. roughness
(paper Fig. 10, bottom; §5.2 LTC shading, Eqs. 14-16).

Spot the cow is a GGX ``RoughConductor`` (``alpha`` = GGX roughness^2, as Mitsuba) on a
diffuse ground, lit by two area lights and rendered with ``render(mode="direct")``. The
derivative of every pixel with respect to the cow's ``alpha`` is one Jacobian-vector product
through the LTC table interpolation (paper Eqs. 15-16): rougher means dimmer, wider
highlights, so the highlight centres turn blue and their rims red. Both are saved as PNGs
(image sRGB, derivative summed over R, G, B in a symmetric blue-white-red map).

Usage:
    python examples/roughness_gradient.py --width 256 --height 256 --alpha 0.2 --out out/roughness
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from tqdm import tqdm

import torchvec
from figures import image_and_derivative, square_light  # shared by the example scripts

D = torch.float64
SPOT = Path(torchvec.__file__).resolve().parent / "data" / "meshes" / "spot.obj"


def build_scene(args) -> torchvec.Scene:
    cow = torchvec.load_mesh(args.mesh, dtype=D, name="cow")
    cow.material = torchvec.RoughConductor(
        alpha=torch.tensor(args.alpha, dtype=D), specular_reflectance=torch.tensor([0.95, 0.75, 0.45], dtype=D)
    )
    floor_y = float(cow.vertices[:, 1].min())
    ground = torchvec.Mesh(
        torch.tensor([[-5.0, floor_y, -5], [5, floor_y, -5], [5, floor_y, 5], [-5, floor_y, 5]], dtype=D),
        torch.tensor([[0, 2, 1], [0, 3, 2]]),  # front +y
        torchvec.Diffuse(torch.tensor([0.6, 0.6, 0.6], dtype=D)),
        name="ground",
    )
    lights = [
        square_light((-1.0, 2.0, -1.4), 0.6, (6.0, 6.0, 6.0), "key"),
        square_light((1.8, 1.4, -0.2), 0.4, (4.0, 4.5, 6.0), "fill"),
    ]
    cam = torchvec.Camera.look_at(
        torch.tensor(args.origin, dtype=D),
        torch.tensor([0.0, 0.1, 0.0], dtype=D),
        torch.tensor([0.0, 1.0, 0.0], dtype=D),
        fov=args.fov,
        width=args.width,
        height=args.height,
    )
    return torchvec.Scene([cow, ground], lights, camera=cam, background=torch.full((3,), 0.02, dtype=D))


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--mesh", default=str(SPOT), help="mesh file (OBJ, PLY, ...)")
    p.add_argument("--width", type=int, default=256, help="image width in pixels")
    p.add_argument("--height", type=int, default=256, help="image height in pixels")
    p.add_argument("--alpha", type=float, default=0.2, help="GGX alpha of the cow, in (0, 1]")
    p.add_argument("--fov", type=float, default=40.0, help="horizontal field of view, degrees")
    p.add_argument("--origin", type=float, nargs=3, default=(1.9, 1.0, -2.7), help="camera position (Spot faces -z)")
    p.add_argument("--tile", type=int, default=16, help="tile size of the visibility engine")
    p.add_argument("--percentile", type=float, default=99.5, help="|derivative| percentile mapped to full colour")
    p.add_argument("--out", default="out/roughness_gradient", help="output directory")
    args = p.parse_args(argv)
    if not 0.0 < args.alpha <= 1.0:
        p.error("--alpha must be in (0, 1]")

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scene = build_scene(args)
    material = scene.meshes[0].material

    def image_at(alpha: torch.Tensor) -> torch.Tensor:
        material.alpha = alpha
        return torchvec.render(scene, mode="direct", tile=args.tile)

    with tqdm(total=3, desc="roughness gradient", unit="step") as bar:
        t_fwd, t_jvp, vmax = image_and_derivative(image_at, out, args.percentile, bar, at=args.alpha)

    print(f"cow: {scene.meshes[0].num_faces} faces, alpha {args.alpha}, {args.width}x{args.height} pixels")
    print(f"image {t_fwd:.2f} s, derivative (jvp) {t_jvp:.2f} s; range +-{vmax:.4g} (sum of RGB per unit of alpha)")
    print(f"wrote {out / 'image.png'} and {out / 'derivative.png'}")


if __name__ == "__main__":
    main()
