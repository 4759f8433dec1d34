"""Input checks shared by the public functions: clear errors that name the argument.

``as_float_tensor`` returns the caller's tensor itself so that autograd graphs stay intact
(scene model, camera); ``check_float_tensor`` returns a detached float64 copy for the engine.
"""

from __future__ import annotations

import torch


def check_float_tensor(x, name: str, shape: tuple) -> torch.Tensor:
    """Check a float tensor's type, shape, device and finiteness; return a float64 CPU copy
    for the C++ engine (detached: the engine is not differentiable, provenance is).

    ``shape`` holds an int per fixed dimension and None where any size is accepted.
    """
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    return as_float_tensor(x, name, shape).detach().to(torch.float64).contiguous()

def check_convex_window(win: torch.Tensor, name: str) -> None:
    """A window must be a strictly convex counter-clockwise polygon inside [-1, 1]^2."""
    k = win.shape[0]
    if k < 3:
        raise ValueError(f"{name} must have at least 3 corners, got {k}")
    if (win.abs() > 1.0 + 1e-12).any():
        raise ValueError(f"{name} must lie inside [-1, 1]^2 (the engine's fixed-point range)")
    d1 = win.roll(-1, 0) - win
    d2 = win.roll(-2, 0) - win.roll(-1, 0)
    turn = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    if (turn <= 0).any():
        raise ValueError(f"{name} must be a strictly convex counter-clockwise polygon")
    # A convex CCW polygon turns exactly once: the edge directions' winding is 2*pi.
    ang = torch.atan2(d1[:, 1], d1[:, 0])
    dang = torch.remainder(ang.roll(-1) - ang, 2 * torch.pi)
    if abs(float(dang.sum()) - 2 * torch.pi) > 1e-6:
        raise ValueError(f"{name} must be a simple convex polygon (it winds more than once)")


def as_float_tensor(value, name: str, shape: tuple, *, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Return ``value`` as a finite float tensor of the given shape, without breaking autograd.

    A tensor input is returned as is (same object, so gradients reach it); Python numbers and
    sequences become a new tensor of ``dtype``.

    Args:
        value: tensor, number or nested sequence of numbers.
        name: argument name used in error messages.
        shape: one entry per dimension, an int or None (any size).
        dtype: dtype for non-tensor input.

    Raises:
        TypeError: not a tensor/number/sequence, or a non-float tensor.
        ValueError: wrong shape, NaN/inf, or a non-CPU tensor.
    """
    if not isinstance(value, torch.Tensor):
        try:
            value = torch.as_tensor(value, dtype=dtype)
        except (TypeError, ValueError, RuntimeError) as err:
            raise TypeError(f"{name} must be a float tensor or numbers, got {type(value).__name__}") from err
    if not value.dtype.is_floating_point:
        raise TypeError(f"{name} must be a floating point tensor, got dtype {value.dtype}")
    if value.dim() != len(shape) or any(s is not None and s != d for s, d in zip(shape, value.shape)):
        want = "[" + ", ".join("*" if s is None else str(s) for s in shape) + "]"
        raise ValueError(f"{name} must have shape {want}, got {list(value.shape)}")
    if value.device.type != "cpu":
        raise ValueError(f"{name} must be on the CPU (torchvec is CPU-only for now), got device {value.device}")
    if not all_finite(value.detach()):
        raise ValueError(f"{name} contains NaN or infinite values")
    return value


def all_finite(x: torch.Tensor) -> bool:
    """True when no element of the float tensor ``x`` is NaN or infinite.

    A NaN or an infinity makes the sum NaN or infinite whatever else is summed, so a
    finite sum proves every element finite. Only a sum that overflows from finite values
    needs the elementwise test. This matters for big inputs: ``isfinite(x).all()``
    writes a boolean mask and takes 0.15 s on a 1.6M-triangle beam (6% of the beam).
    """
    if x.numel() == 0:
        return True
    return bool(torch.isfinite(x.sum())) or bool(torch.isfinite(x).all())


def check_name(name, what: str) -> str:
    """A non-empty ``str`` object name, else TypeError naming ``what``."""
    if not isinstance(name, str) or not name:
        raise TypeError(f"{what} name must be a non-empty str, got {name!r}")
    return name
