"""What the example scripts share: the derivative colour map, sRGB PNG output, the
image-and-derivative measurement they all make, and a square area light.

Kept next to the scripts (run as ``python examples/NAME.py``, which puts this folder on
``sys.path``) rather than in the package: it is presentation, not rendering.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from skimage.io import imsave

import torchvec

# Endpoints of the diverging map (the blue and red of Moreland's "cool to warm").
_BLUE = np.array([0.230, 0.299, 0.754])
_RED = np.array([0.706, 0.016, 0.150])


def diverging(values: np.ndarray, vmax: float) -> np.ndarray:
    """Map ``values [H, W]`` in ``[-vmax, vmax]`` to RGB ``[H, W, 3]`` in [0, 1]: blue-white-red."""
    x = np.clip(values / vmax, -1.0, 1.0)[..., None] if vmax > 0 else np.zeros(values.shape + (1,))
    white = np.ones(3)
    return np.where(x < 0, white + (-x) * (_BLUE - white), white + x * (_RED - white))


def to_srgb8(linear: np.ndarray) -> np.ndarray:
    """Linear RGB in [0, 1] to 8-bit sRGB (the transfer function Mitsuba uses for PNG)."""
    c = np.clip(linear, 0.0, 1.0)
    s = np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1 / 2.4) - 0.055)
    return np.round(s * 255).astype(np.uint8)


def image_and_derivative(image_at: Callable[[torch.Tensor], torch.Tensor], out: Path, percentile: float, bar,
                         at: float = 0.0):
    """Render ``image_at(at)``, its derivative in the scalar parameter there (one jvp), save both.

    ``out/image.png`` is the sRGB image, ``out/derivative.png`` the derivative summed over
    RGB in :func:`diverging` with its ``percentile`` of ``|derivative|`` at full colour.
    ``bar`` (tqdm) advances once per step. Returns ``(t_image, t_derivative, vmax)``.
    """
    x0, one = torch.tensor(at, dtype=torch.float64), torch.ones((), dtype=torch.float64)
    t0 = time.perf_counter()
    with torch.no_grad():
        image = image_at(x0)
    t_image = time.perf_counter() - t0
    bar.set_postfix_str("image done")
    bar.update()

    t0 = time.perf_counter()
    _, d_image = torch.autograd.functional.jvp(image_at, (x0,), (one,))
    t_derivative = time.perf_counter() - t0
    bar.set_postfix_str("derivative done")
    bar.update()

    d = d_image.sum(-1).numpy()
    vmax = float(np.percentile(np.abs(d), percentile)) or float(np.abs(d).max())
    imsave(out / "image.png", to_srgb8(image.numpy()), check_contrast=False)
    imsave(out / "derivative.png", to_srgb8(diverging(d, vmax)), check_contrast=False)
    bar.update()
    return t_image, t_derivative, vmax


def square_light(centre, half: float, radiance, name: str, dtype=torch.float64) -> torchvec.AreaLight:
    """A horizontal square emitting downward: wound counter-clockwise seen from below."""
    cx, cy, cz = centre
    v = torch.tensor(
        [[cx - half, cy, cz - half], [cx + half, cy, cz - half], [cx + half, cy, cz + half], [cx - half, cy, cz + half]],
        dtype=dtype,
    )
    return torchvec.AreaLight(v, torch.tensor([[0, 1, 2], [0, 2, 3]]), radiance=torch.tensor(radiance, dtype=dtype), name=name)
