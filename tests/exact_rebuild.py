"""Test-only oracle: the exact derivative of rebuilt vertices, in rational arithmetic.

Forward-mode dual numbers over ``fractions.Fraction`` evaluate the formulas of
``torchvec.provenance`` (lines, depth planes, crossings) without rounding, so the result is
the true derivative of the float64 inputs' rebuild: a referee for float64 implementations
that round differently (torch's and the fused C++ kernel).
"""

from fractions import Fraction

import torch

from torchvec import provenance as P


class Dual:
    """A value and its derivative along one input coordinate, both exact rationals."""

    def __init__(self, value, deriv=Fraction(0)):
        self.v, self.d = Fraction(value), Fraction(deriv)

    @staticmethod
    def lift(x):
        return x if isinstance(x, Dual) else Dual(x)

    def __add__(self, o):
        o = Dual.lift(o)
        return Dual(self.v + o.v, self.d + o.d)

    __radd__ = __add__

    def __sub__(self, o):
        o = Dual.lift(o)
        return Dual(self.v - o.v, self.d - o.d)

    def __rsub__(self, o):
        return Dual.lift(o) - self

    def __mul__(self, o):
        o = Dual.lift(o)
        return Dual(self.v * o.v, self.d * o.v + self.v * o.d)

    __rmul__ = __mul__

    def __truediv__(self, o):
        o = Dual.lift(o)
        return Dual(self.v / o.v, (self.d * o.v - self.v * o.d) / (o.v * o.v))

    def __neg__(self):
        return Dual(-self.v, -self.d)


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def names_triangle(row, i: int) -> bool:
    if row[0] == P.TRIANGLE_VERTEX:
        return row[1] == i
    if row[0] != P.CROSSING:
        return False
    return any((row[s] == P.TRIANGLE_EDGE and row[s + 1] == i) or (row[s] == P.PENETRATION and i in row[s + 1 : s + 3])
               for s in (1, 4))


def triangle_gradient(prov, tri, window, grid, weights, i: int) -> torch.Tensor:
    """Exact d/d(triangles[i]) ``[3, 3]`` of ``sum(weights * vertices)`` (float64 result)."""
    rows = [(r, prov[r].tolist()) for r in range(prov.shape[0]) if names_triangle(prov[r].tolist(), i)]
    out = torch.zeros(9, dtype=torch.float64)
    for c in range(9):
        def point(t, k):
            return [Dual(float(tri[t, k, d]), 1 if (t == i and 3 * k + d == c) else 0) for d in range(3)]

        def plane(t):
            p = [point(t, k) for k in range(3)]
            n = _cross([p[1][d] - p[0][d] for d in range(3)], [p[2][d] - p[0][d] for d in range(3)])
            a, b = -n[0] / n[2], -n[1] / n[2]
            return (a, b, p[0][2] - a * p[0][0] - b * p[0][1])

        def line(kind, a, b):
            if kind == P.TRIANGLE_EDGE:
                p, q = point(a, b), point(a, (b + 1) % 3)
                return _cross((p[0], p[1], Dual(1)), (q[0], q[1], Dual(1)))
            if kind == P.WINDOW_EDGE:
                p, q = window[a].tolist(), window[(a + 1) % window.shape[0]].tolist()
                return _cross((Dual(p[0]), Dual(p[1]), Dual(1)), (Dual(q[0]), Dual(q[1]), Dual(1)))
            if kind == P.PENETRATION:
                pa, pb = plane(a), plane(b)
                return tuple(pa[k] - pb[k] for k in range(3))
            axis = 0 if kind in (P.GRID_X, P.CELL_X) else 1
            if kind in (P.CELL_X, P.CELL_Y):
                coord = Fraction(a) * Fraction(P.CELL_SCALE)
            else:
                coord = Fraction(grid[axis]) + Fraction(a) * Fraction(grid[2 + axis])
            return (Dual(1 - axis), Dual(axis), Dual(-coord))

        total = Fraction(0)
        for r, row in rows:
            if row[0] == P.TRIANGLE_VERTEX:
                p = point(row[1], row[2])
                x, y = p[0], p[1]
            else:
                h = _cross(line(*row[1:4]), line(*row[4:7]))
                x, y = h[0] / h[2], h[1] / h[2]
            total += Fraction(float(weights[r, 0])) * x.d + Fraction(float(weights[r, 1])) * y.d
        out[c] = float(total)
    return out.reshape(3, 3)
