"""Bad input to ``torchvec.vectorize`` raises ValueError or TypeError naming the argument."""

import math

import pytest
import torch

import torchvec


def _tri(n=2, dtype=torch.float64):
    t = torch.tensor([[-0.5, -0.5, 0.5], [0.5, -0.5, 0.5], [0.0, 0.5, 0.5]], dtype=dtype)
    return t.expand(n, 3, 3).clone()


def _tri_with(index, value):
    t = _tri()
    t[index] = value
    return t


SQUARE = [[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]


def test_smoke():
    # The good versions of everything below are accepted.
    vis = torchvec.vectorize(_tri(), labels=torch.tensor([0, 1]), window=torch.tensor(SQUARE, dtype=torch.float64))
    assert len(vis) >= 1
    torchvec.vectorize(_tri(dtype=torch.float32), labels=torch.tensor([3, 3], dtype=torch.int32))


BAD_TRIANGLES = {
    "list": (TypeError, lambda: _tri().tolist()),
    "numpy": (TypeError, lambda: _tri().numpy()),
    "int64": (TypeError, lambda: _tri().to(torch.int64)),
    "bool": (TypeError, lambda: _tri() > 0),
    "complex": (TypeError, lambda: _tri().to(torch.complex128)),
    "2d": (ValueError, lambda: _tri()[0]),
    "4d": (ValueError, lambda: _tri()[None]),
    "two_coords": (ValueError, lambda: _tri()[:, :, :2]),
    "four_coords": (ValueError, lambda: torch.cat([_tri(), _tri()[:, :, :1]], dim=2)),
    "quads": (ValueError, lambda: torch.cat([_tri(), _tri()[:, :1]], dim=1)),
    "nan": (ValueError, lambda: _tri_with((1, 2, 0), math.nan)),
    "inf": (ValueError, lambda: _tri_with((0, 0, 1), math.inf)),
    "nan_depth": (ValueError, lambda: _tri_with((0, 1, 2), math.nan)),
    "neg_inf_depth": (ValueError, lambda: _tri_with((1, 0, 2), -math.inf)),
}


@pytest.mark.parametrize("case", list(BAD_TRIANGLES))
def test_exception_triangles(case):
    err, make = BAD_TRIANGLES[case]
    with pytest.raises(err, match="triangles"):
        torchvec.vectorize(make())


BAD_LABELS = {
    "list": (TypeError, lambda n: list(range(n))),
    "float": (TypeError, lambda n: torch.arange(n, dtype=torch.float64)),
    "bool": (TypeError, lambda n: torch.ones(n, dtype=torch.bool)),
    "too_short": (ValueError, lambda n: torch.arange(n - 1)),
    "too_long": (ValueError, lambda n: torch.arange(n + 1)),
    "2d": (ValueError, lambda n: torch.arange(n)[None]),
    "scalar": (ValueError, lambda n: torch.tensor(0)),
    "negative": (ValueError, lambda n: torch.tensor([0, -1])),
}


@pytest.mark.parametrize("case", list(BAD_LABELS))
def test_exception_labels(case):
    err, make = BAD_LABELS[case]
    with pytest.raises(err, match="labels"):
        torchvec.vectorize(_tri(2), labels=make(2))


def test_exception_labels_for_no_triangles():
    with pytest.raises(ValueError, match="labels"):
        torchvec.vectorize(torch.zeros(0, 3, 3), labels=torch.tensor([0]))


def _pentagram():
    pts = [(0.9 * math.cos(a), 0.9 * math.sin(a)) for a in (math.pi / 2 + 4 * math.pi * k / 5 for k in range(5))]
    return torch.tensor(pts, dtype=torch.float64)


BAD_WINDOWS = {
    "list": (TypeError, lambda: SQUARE),
    "int": (TypeError, lambda: torch.tensor(SQUARE).to(torch.int64)),
    "1d": (ValueError, lambda: torch.tensor(SQUARE).flatten()),
    "3_columns": (ValueError, lambda: torch.tensor([[*p, 0.0] for p in SQUARE])),
    "two_corners": (ValueError, lambda: torch.tensor(SQUARE[:2])),
    "clockwise": (ValueError, lambda: torch.tensor(SQUARE[::-1])),
    "non_convex": (ValueError, lambda: torch.tensor([[-1.0, -1.0], [1.0, -1.0], [0.0, 0.0], [1.0, 1.0], [-1.0, 1.0]])),
    "self_crossing": (ValueError, lambda: torch.tensor([[-1.0, -1.0], [1.0, 1.0], [1.0, -1.0], [-1.0, 1.0]])),
    "pentagram": (ValueError, _pentagram),
    "outside_unit_square": (ValueError, lambda: torch.tensor([[-2.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])),
    "nan": (ValueError, lambda: torch.tensor([[math.nan, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])),
    "inf": (ValueError, lambda: torch.tensor([[-1.0, -1.0], [math.inf, -1.0], [1.0, 1.0], [-1.0, 1.0]])),
    "repeated_corner": (ValueError, lambda: torch.tensor([[-1.0, -1.0], [1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])),
}


@pytest.mark.parametrize("case", list(BAD_WINDOWS))
def test_exception_window(case):
    err, make = BAD_WINDOWS[case]
    with pytest.raises(err, match="window"):
        torchvec.vectorize(_tri(), window=make())


def test_exception_insertion_order():
    with pytest.raises(ValueError, match="insertion_order"):
        torchvec.vectorize(_tri(), insertion_order="random")


def test_exception_window_for_no_triangles():
    # The window is checked even when there is nothing to insert.
    with pytest.raises(ValueError, match="window"):
        torchvec.vectorize(torch.zeros(0, 3, 3), window=torch.tensor(SQUARE[::-1]))


def test_huge_finite_values_are_not_mistaken_for_infinities():
    # Finite values whose sum overflows: the finiteness check falls back to the
    # elementwise test instead of rejecting them. Depths this large are legal input.
    t = _tri(4)
    t[:, :, 2] = 1e308
    vis = torchvec.vectorize(t)
    assert math.isclose(float(vis.areas().sum()), 4.0, rel_tol=1e-9)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_among_huge_values(bad):
    # A non-finite entry is caught whatever the others sum to.
    t = _tri(4)
    t[:, :, 2] = 1e308
    t[3, 1, 2] = bad
    with pytest.raises(ValueError, match="triangles contains NaN or infinite"):
        torchvec.vectorize(t)
