"""Benchmark of ``torchvec.shadow_beams.visible_light_polygons``: cost per shadow beam.

Scene (issue 4's benchmark, one light): the spot cow (torchvec/data/meshes/spot.obj) on a
ground quad, one quad light above it (the layout of tests/test_shadow_beams.py's spot-cow
test). Cases:

* ``ground``: N random points on the ground under and around the cow (normal +y), where
  the cow casts umbrae and penumbrae;
* ``cow``: N random points on the cow's own surface (normal = face normal, own_face set),
  where the cow shadows itself.

Each case runs every occlusion path (``--modes``): ``depth`` (the full engine, depths
resolved), ``subtract`` (occluders' outlines cut out of the planar light),
``subtract+closed`` (also leaving out the closed cow's far layer) and
``subtract+closed+outline`` (cutting out only the occluders along the outline of their union,
``torchvec.mesh_adjacency``: the renderer's default, each beam querying the scene BVH itself)
``outline-lists`` (the same, fed with one batched frustum query's candidate lists, as
before the beams queried the tree: ``torchvec.shadow_beams._BEAMS_QUERY_THE_TREE``) and
``outline+boxes`` (the renderer's default: no beam where a box inside the closed cow
proves the light hidden, ``torchvec.closed_meshes.interior_boxes``; the boxes are found
once per case, outside the timing, as the renderer finds them once per render). Times per
beam divide by the beams made without boxes in every mode.

For each case, path and thread count (OMP_NUM_THREADS=1 and 2, one subprocess each, since the
OpenMP team size is fixed at start-up) it reports the best of ``--repeats`` runs: wall and
CPU (process_time, all threads) microseconds per beam of the whole call, the part spent in
the discrete C++ stages (``_engine_chunks``: beam set-up, frustum query, engine) and the rest
(rebuild of the directions from provenance, horizon clip), plus candidates per beam
(frustum-query hits), beams, polygons per point.

    python benchmarks/bench_shadow_beams.py                 # writes results/shadow_beams.json
    python benchmarks/bench_shadow_beams.py --points 500 --repeats 1 --threads 1   # quick
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results" / "shadow_beams.json"
SPOT = ROOT / "torchvec" / "data" / "meshes" / "spot.obj"


# visible_light_polygons keyword arguments of each occlusion path (closed: filled in per scene).
MODES = {"depth": dict(subtract=False), "subtract": dict(subtract=True), "subtract+closed": dict(subtract=True, closed=True),
         "subtract+closed+outline": dict(subtract=True, closed=True, neighbors=True),
         "outline-lists": dict(subtract=True, closed=True, neighbors=True, lists=True),
         "outline+boxes": dict(subtract=True, closed=True, neighbors=True, boxes=True)}


def _parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--points", type=int, default=3000, help="shading points per case")
    p.add_argument("--repeats", type=int, default=3, help="timed runs per measurement; the best is reported")
    p.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="OMP_NUM_THREADS values")
    p.add_argument("--cases", nargs="+", default=["ground", "cow"], choices=["ground", "cow"])
    p.add_argument("--out", type=Path, default=RESULTS, help="JSON output")
    p.add_argument("--modes", nargs="+", default=list(MODES), choices=list(MODES),
                   help="occlusion paths to time: the full depth engine, subtraction from the planar light, "
                        "subtraction with the closed cow's far layer left out, and that with only the occluders "
                        "along the union's outline cut out (the renderer's default)")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    return p.parse_args(argv)


def scene():
    """(triangles [F, 3, 3] float64, emitter [F]) of the cow, the ground and the light."""
    import torch

    from torchvec.mesh_io import load_mesh

    cow = load_mesh(str(SPOT), dtype=torch.float64).triangles().to(torch.float64)
    lo, hi = cow.reshape(-1, 3).min(0).values, cow.reshape(-1, 3).max(0).values
    ext, g = float((hi - lo).max()), float(lo[1])
    cx, cz = float(lo[0] + hi[0]) / 2, float(lo[2] + hi[2]) / 2

    def yquad(x0, x1, z0, z1, y, down):
        a, b, c, d = [x0, y, z0], [x1, y, z0], [x1, y, z1], [x0, y, z1]
        return torch.tensor([[a, b, c], [a, c, d]] if down else [[a, c, b], [a, d, c]], dtype=torch.float64)

    ground = yquad(cx - 2 * ext, cx + 2 * ext, cz - 2 * ext, cz + 2 * ext, g, down=False)
    light = yquad(cx - 0.3 * ext, cx + 0.1 * ext, cz - 0.2 * ext, cz + 0.2 * ext, float(hi[1]) + 0.8 * ext, down=True)
    tris = torch.cat([cow, ground, light])
    emitter = torch.full((tris.shape[0],), -1, dtype=torch.int64)
    emitter[-2:] = 0
    return tris, emitter, cow.shape[0], (cx, g, cz, ext)


def shading_points(case: str, n: int):
    """(points, normals, own_face) of a case, fixed seed."""
    import numpy as np
    import torch

    tris, emitter, num_cow, (cx, g, cz, ext) = scene()
    rng = np.random.default_rng(7)
    if case == "ground":
        u = rng.uniform(-0.6, 0.6, (n, 2))
        pts = torch.tensor(np.c_[cx + u[:, 0] * ext, np.full(n, g), cz + u[:, 1] * ext], dtype=torch.float64)
        nrm = torch.tensor([[0.0, 1.0, 0.0]], dtype=torch.float64).expand(n, 3).contiguous()
        own = torch.full((n,), -1, dtype=torch.int64)  # the ground is edge-on from its points: left out anyway
        return tris, emitter, pts, nrm, own
    cow = tris[:num_cow].numpy()
    e1, e2 = cow[:, 1] - cow[:, 0], cow[:, 2] - cow[:, 0]
    area = 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)
    face = rng.choice(num_cow, size=n, p=area / area.sum())
    r1, r2 = rng.uniform(size=(2, n))
    s = np.sqrt(r1)
    b = np.c_[1 - s, s * (1 - r2), s * r2]
    pts = np.einsum("nk,nkc->nc", b, cow[face])
    nrm = np.cross(e1[face], e2[face])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return (tris, emitter, torch.tensor(pts), torch.tensor(nrm), torch.tensor(face, dtype=torch.int64))


def _worker(args) -> dict:
    """One thread count (this process's OMP_NUM_THREADS): every case, best of repeats."""
    import torch

    import torchvec.shadow_beams as sb
    from torchvec.closed_meshes import closed_surface_ids, interior_boxes
    from torchvec.mesh_adjacency import face_neighbors
    from torchvec.scene_bvh import SceneBVH

    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    engine_time = [0.0, 0.0]
    inner = sb._engine_chunks

    def timed(*a, **k):  # the time spent producing each chunk's table, not consuming it
        chunks = inner(*a, **k)
        while True:
            w0, c0 = time.perf_counter(), time.process_time()
            t = next(chunks, None)
            engine_time[0] += time.perf_counter() - w0
            engine_time[1] += time.process_time() - c0
            if t is None:
                return
            yield t

    sb._engine_chunks = timed
    out = {}
    for case in args.cases:
        tris, emitter, pts, nrm, own = shading_points(case, args.points)
        bvh = SceneBVH(tris)
        # Statistics (independent of the timed path): beams and frustum-query candidates.
        point, light, frame, window, hull, hull_size, near, far, corners = torch.ops.torchvec.shadow_beam_setup(
            tris, emitter, pts, nrm, own, sb.MAX_LIGHT_HALF_ANGLE)
        hits = bvh.query_batch(pts[point], corners, near, far, axes=frame[:, 2].contiguous())
        beams = int(point.shape[0])
        cand = (hits.offsets[1:] - hits.offsets[:-1]).double()
        closed = closed_surface_ids(tris, torch.tensor([0, tris.shape[0] - 4, tris.shape[0]]))
        neighbors = face_neighbors(tris)
        boxes = interior_boxes(tris, closed)
        us = 1e6 / max(beams, 1)
        out[case] = dict(points=args.points, beams=beams,
                         candidates_per_beam=dict(mean=float(cand.mean()), median=float(cand.median()),
                                                  p90=float(cand.quantile(0.9))), modes={})
        best = {m: None for m in args.modes}
        for _ in range(args.repeats):  # modes interleaved: a shared machine's noise hits them alike
            for mode in args.modes:
                kw = dict(MODES[mode])
                sb._BEAMS_QUERY_THE_TREE = not kw.pop("lists", False)
                if kw.get("closed"):
                    kw["closed"] = closed
                if kw.get("neighbors"):
                    kw["neighbors"] = neighbors
                if kw.pop("boxes", False):
                    kw["interior_boxes"] = boxes
                engine_time[:] = [0.0, 0.0]
                w0, c0 = time.perf_counter(), time.process_time()
                lp = sb.visible_light_polygons(tris, emitter, pts, nrm, own, bvh=bvh, **kw)
                wall, cpu = time.perf_counter() - w0, time.process_time() - c0
                row = dict(wall=wall, cpu=cpu, engine_wall=engine_time[0], engine_cpu=engine_time[1],
                           polygons=len(lp), vertices=int(lp.directions.shape[0]))
                if best[mode] is None or row["wall"] < best[mode]["wall"]:
                    best[mode] = row
        for mode, b in best.items():
            out[case]["modes"][mode] = dict(
                polygons_per_point=b["polygons"] / args.points, vertices=b["vertices"],
                us_per_beam=dict(wall=b["wall"] * us, cpu=b["cpu"] * us,
                                 discrete_wall=b["engine_wall"] * us, discrete_cpu=b["engine_cpu"] * us,
                                 rebuild_wall=(b["wall"] - b["engine_wall"]) * us,
                                 rebuild_cpu=(b["cpu"] - b["engine_cpu"]) * us),
                seconds=b)
    return out


def main(argv=None):
    args = _parse_args(argv)
    if args.worker:
        print(json.dumps(_worker(args)))
        return
    results = {}
    for threads in args.threads:
        env = dict(os.environ, OMP_NUM_THREADS=str(threads))
        cmd = [sys.executable, __file__, "--worker", "--points", str(args.points), "--repeats", str(args.repeats),
               "--cases", *args.cases, "--modes", *args.modes]
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
        res = json.loads(proc.stdout.strip().splitlines()[-1])
        results[str(threads)] = res
        for case, r in res.items():
            for mode, m in r["modes"].items():
                u = m["us_per_beam"]
                print(f"threads={threads} {case:6s} {mode:15s} beams={r['beams']:6d} "
                      f"cand/beam={r['candidates_per_beam']['mean']:6.1f} poly/pt={m['polygons_per_point']:5.2f}  "
                      f"us/beam wall={u['wall']:7.1f} cpu={u['cpu']:7.1f} "
                      f"(discrete {u['discrete_wall']:6.1f}, rebuild {u['rebuild_wall']:6.1f})", flush=True)
    import torch

    doc = dict(benchmark="shadow_beams", scene="spot cow + ground quad + one quad light", machine=platform.node(),
               cpu_count=os.cpu_count(), torch=torch.__version__, python=platform.python_version(),
               git=subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                                  text=True).stdout.strip(),
               time=time.strftime("%Y-%m-%d %H:%M:%S"), results=results)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=2) + "\n")


if __name__ == "__main__":
    main()
