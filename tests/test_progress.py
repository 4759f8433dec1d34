"""render(..., progress=...): the stages and counts a long render reports as it goes."""

import pytest
import torch

import torchvec
from test_render_direct import down_camera, ground, square_light, t
from torchvec import direct, shadow_beams


def _penumbra_scene(size=12):
    occluder = torchvec.Mesh(
        t(-0.25, -0.6, 0.8, 0.05, -0.6, 0.75, 0.05, 0.4, 0.85, -0.25, 0.4, 0.8).reshape(4, 3),
        torch.tensor([[0, 1, 2], [0, 2, 3]]), torchvec.Diffuse(t(0.5, 0.5, 0.5)), name="occluder")
    light = square_light(half=0.4, height=1.5, radiance=(4.0, 4.0, 4.0))
    cam = down_camera(size, size, origin=(0.05, 0.02, 0.5), fov=100.0)
    return torchvec.Scene([ground((0.9, 0.9, 0.9)), occluder], [light], camera=cam)


def _stages(log):
    """[(stage, calls, final done, final total)] in order, checking the counts on the way."""
    out = []
    for stage, done, total in log:
        if not out or out[-1][0] != stage:
            assert stage not in [s for s, *_ in out], f"stage {stage} began twice"
            out.append([stage, 0, 0, 0])
        entry = out[-1]
        assert 0 <= done <= total, (stage, done, total)
        assert done >= entry[2] and total >= entry[3], "counts went back"
        entry[1:] = [entry[1] + 1, done, total]
    return [tuple(e) for e in out]


@pytest.mark.parametrize("batched", [False, True])
def test_direct_render_reports_every_stage_to_completion(monkeypatch, batched):
    scene = _penumbra_scene()
    if batched:  # several batches of groups, each traced in several chunks
        monkeypatch.setattr(direct, "_GROUPS_PER_BATCH", 16)
        monkeypatch.setattr(shadow_beams, "_POINTS_PER_TRACED_CHUNK", 5)
    log = []
    image = torchvec.render(scene, mode="direct", refine=1.0, progress=lambda *r: log.append(r))
    stages = _stages(log)
    assert [s for s, *_ in stages] == ["visibility", "shading", "refining"]
    assert stages[0][2:] == (1, 1)
    for stage, calls, done, total in stages[1:]:
        assert total > 0 and done == total, (stage, done, total)
        if batched:  # a report per chunk of 5 points, not only per batch of 16
            assert calls >= total // 5, f"{stage}: {calls} reports for {total} points"
    # The shading stage counts shading points: at least one per covered pixel.
    assert stages[1][3] >= 12 * 12
    torch.testing.assert_close(image, torchvec.render(scene, mode="direct", refine=1.0), rtol=0, atol=0)


def test_albedo_render_reports_visibility_only():
    log = []
    torchvec.render(_penumbra_scene(), progress=lambda *r: log.append(r))
    assert _stages(log) == [("visibility", 2, 1, 1)]


def test_progress_true_draws_bars_on_stderr(capsys):
    torchvec.render(_penumbra_scene(8), mode="direct", progress=True)
    err = capsys.readouterr().err
    for stage in ("visibility", "shading", "refining"):
        assert f"torchvec {stage}" in err
    assert "100%" in err


def test_no_progress_reports_nothing_and_leaves_no_state():
    from torchvec import progress

    torchvec.render(_penumbra_scene(8), mode="direct", progress=False)
    assert progress.current() is None
    log = []
    torchvec.render(_penumbra_scene(8), mode="direct", progress=lambda *r: log.append(r))
    assert log and progress.current() is None


@pytest.mark.parametrize("bad", ["yes", 3, 1.0])
def test_bad_progress_is_refused_by_name(bad):
    with pytest.raises(TypeError, match="progress"):
        torchvec.render(_penumbra_scene(8), mode="direct", progress=bad)
