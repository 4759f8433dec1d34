"""Where the shadow beams' time goes, by kind of beam (issue 4's render, bench_direct's scene).

The direct renderer's shadow beams are most of a render's time (~80% at 512^2). This runs
``bench_direct``'s scene (the 23k-face cow, a ground, 3 area lights) through
``torchvec.render(mode="direct")`` once to collect its shading points (first pass and
refinement), then traces their beams again with ``torchvec.shadow_beams.beam_statistics``,
which times every beam on its thread, and prints per kind of beam:

    lit        the light's polygons came out and nothing was cut (no occluder edge
               crossed the light: most beams, cheap)
    partial    polygons came out after cuts along occluder edges (penumbra)
    dark       no polygon came out (wholly shadowed)

with the number of beams, their share of the beam time, microseconds per beam, and means
of what a beam did (candidate faces from the scene BVH, pieces handed to the engine,
cuts, polygons kept). One thread by default, so that a beam's time is its own.

    python benchmarks/bench_beam_categories.py --size 512 --json benchmarks/results/beam_categories.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _git() -> dict:
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=HERE, capture_output=True, text=True).stdout.strip()
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=HERE,
                                    capture_output=True, text=True).stdout.strip())
    except OSError:
        return {}
    return {"commit": commit, "dirty": dirty}


def shading_inputs(scene):
    """The renderer's shadow-beam inputs for ``scene``: its surface table and every call's
    points, normals and own faces, concatenated (one forward render, no gradients)."""
    import torch

    import torchvec
    from torchvec import direct

    calls = []
    original = direct._light_polygons

    def record(table, points, normals, own_face):
        calls.append((table, points, normals, own_face))
        return original(table, points, normals, own_face)

    direct._light_polygons = record
    try:
        with torch.no_grad():
            torchvec.render(scene, mode="direct")
    finally:
        direct._light_polygons = original
    table = calls[0][0]
    cat = [torch.cat([c[k] for c in calls]) for k in (1, 2, 3)]
    return table, cat[0], cat[1], cat[2]


def categories(stats) -> dict:
    """Boolean masks [B] of the kinds of beam (see the module docstring)."""
    polys, cuts = stats["polygons"], stats["cuts"]
    return {"lit": (polys > 0) & (cuts == 0), "partial": (polys > 0) & (cuts > 0), "dark": polys == 0}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--size", type=int, default=256, help="image side (default 256; the issue's is 512)")
    p.add_argument("--subdivide", type=int, default=1, help="cow subdivisions (1: 23k faces, the paper's size)")
    p.add_argument("--threads", type=int, default=1, help="OpenMP threads of the beam pass (default 1)")
    p.add_argument("--json", type=Path, default=None, help="write the table here")
    args = p.parse_args(argv)
    os.environ["OMP_NUM_THREADS"] = str(args.threads)  # before torch and the extension load
    import torch

    import torchvec
    from bench_direct import write_scene
    from torchvec.shadow_beams import beam_statistics

    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        xml, cow_faces = write_scene(Path(tmp), args.size, args.subdivide)
        scene = torchvec.load_mitsuba(str(xml))
        t0 = time.perf_counter()
        table, points, normals, own_face = shading_inputs(scene)
        render_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    stats = beam_statistics(table.triangles, table.emitter, points, normals, own_face, closed=table.closed,
                            neighbors=table.neighbors, interior_boxes=table.interior)
    pass_s = time.perf_counter() - t0
    total = float(stats["seconds"].sum())
    rows = []
    for name, mask in categories(stats).items():
        n = int(mask.sum())
        mean = (lambda col: float(stats[col][mask].mean()) if n else 0.0)
        rows.append({"kind": name, "beams": n, "share": n / max(1, mask.numel()),
                     "time_share": float(stats["seconds"][mask].sum()) / total if total else 0.0,
                     "us_per_beam": 1e6 * mean("seconds"), "candidates": mean("candidates"), "pieces": mean("pieces"),
                     "cuts": mean("cuts"), "polygons": mean("polygons")})
    print(f"scene: cow {cow_faces} faces + ground + 3 lights, {args.size}x{args.size}; "
          f"{points.shape[0]} shading points, {stats['seconds'].numel()} beams; {args.threads} thread(s)")
    print(f"render {render_s:.1f} s; beam pass {pass_s:.1f} s, the beams' own time {total:.1f} s ({args.threads} thread(s) each)")
    head = f"{'kind':8s} {'beams':>8s} {'share':>6s} {'time':>6s} {'us/beam':>8s} {'cand.':>6s} {'pieces':>6s} {'cuts':>5s} {'polys':>5s}"
    print(head)
    for r in rows:
        print(f"{r['kind']:8s} {r['beams']:8d} {100 * r['share']:5.1f}% {100 * r['time_share']:5.1f}% "
              f"{r['us_per_beam']:8.1f} {r['candidates']:6.1f} {r['pieces']:6.1f} {r['cuts']:5.1f} {r['polygons']:5.1f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({
            "benchmark": "shadow beams by kind (issue 4's scene)", "argv": sys.argv[1:], "git": _git(),
            "machine": {"cpu": platform.machine(), "logical_cpus": os.cpu_count()},
            "scene": {"cow_faces": cow_faces, "size": args.size, "points": int(points.shape[0]),
                      "beams": int(stats["seconds"].numel())},
            "threads": args.threads, "render_s": render_s, "beam_pass_s": pass_s, "beam_seconds": total,
            "kinds": rows}, indent=2) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    sys.path.insert(0, str(HERE))
    main()
