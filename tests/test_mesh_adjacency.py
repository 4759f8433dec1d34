"""weld_corners (torchvec.mesh_adjacency): one id per distinct corner position, exactly,
against torch.unique as the oracle (same partition of the corners, any numbering)."""

import numpy as np
import pytest
import torch

from torchvec.mesh_adjacency import face_neighbors, weld_corners


def _same_partition(a: torch.Tensor, b: torch.Tensor) -> bool:
    pairs = torch.unique(torch.stack([a.reshape(-1), b.reshape(-1)], 1), dim=0)
    return pairs.shape[0] == int(a.max()) + 1 == int(b.max()) + 1


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_weld_matches_unique(dtype):
    rng = np.random.default_rng(0)
    grid = rng.integers(0, 4, (300, 3, 3)).astype(np.float64) * 0.5  # many repeated corners
    tri = torch.tensor(grid, dtype=dtype)
    tri[:40] *= -1.0  # -0.0 beside +0.0: the same position
    tri[40:50, 0, 0] += 1e-12 if dtype == torch.float64 else 1e-6  # near but not equal: distinct
    vid = weld_corners(tri)
    assert vid.shape == (300, 3) and vid.dtype == torch.int64
    _, ref = torch.unique(tri.reshape(-1, 3).to(torch.float64) + 0.0, dim=0, return_inverse=True)
    assert _same_partition(vid, ref)
    assert weld_corners(tri[:0]).shape == (0, 3)


def test_neighbors_of_a_welded_quad():
    quad = torch.tensor([[[0, 0, 0], [1, 0, 0], [1, 1, 0]], [[0, 0, 0], [1, 1, 0], [0, 1, 0]]], dtype=torch.float64)
    nb = face_neighbors(quad)
    assert nb.tolist() == [[-1, -1, 1], [0, -1, -1]]
