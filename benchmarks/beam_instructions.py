"""Instructions executed by the shadow-beam pass (or one big beam), counted by valgrind's callgrind.

Wall times on a shared 2-core VM drift by 10-20% within minutes, so two builds' beam
passes cannot be told apart by timing when they differ by a few percent. The number of
instructions the C++ pass executes (``tv::shadow_beam_polygons_traced`` and everything it
calls, one thread) does not drift: run this once per build on the same inputs and compare.

    python benchmarks/beam_instructions.py --size 64            # collects inputs, counts
    python benchmarks/beam_instructions.py --inputs in64.pt      # reuse saved inputs
    python benchmarks/beam_instructions.py --dragon base         # torchvec.vectorize instead
    python benchmarks/beam_instructions.py --dragon base --branches   # and mispredicted branches

``--dragon SIZE`` counts one ``torchvec.vectorize`` call (the op ``tvt::vectorize``) on the
dragon in one beam, as ``bench_vectorize`` builds it (SIZE: base, sub1, sub2, simpN);
the 100k dragon takes about half a minute under valgrind, 1.6M about five.

The inputs are every shading point of a ``bench_direct`` render at ``--size`` (first pass
and refinement; ``bench_beam_categories.shading_inputs``), saved with ``--save``. Needs
``valgrind`` (Debian: ``apt-get install valgrind``); a 64^2 render's ~27k beams take about
two minutes under it. Prints the count and the top functions (inclusive).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
TOGGLE = "tv::shadow_beam_polygons_traced*"
TOGGLE_DRAGON = "tvt::vectorize*"


def collect(size: int, path: Path) -> None:
    import torch

    import torchvec
    from bench_beam_categories import shading_inputs
    from bench_direct import write_scene

    with tempfile.TemporaryDirectory() as tmp:
        xml, _ = write_scene(Path(tmp), size, 1)
        table, points, normals, own = shading_inputs(torchvec.load_mitsuba(str(xml)))
    torch.save(dict(triangles=table.triangles, emitter=table.emitter, closed=table.closed,
                    neighbors=table.neighbors, interior=table.interior, points=points, normals=normals, own=own), path)


def run_pass(path: Path) -> None:
    """The traced beam pass on saved inputs, one thread (what callgrind counts)."""
    import torch

    from torchvec.shadow_beams import beam_statistics

    torch.set_num_threads(1)
    d = torch.load(path)
    stats = beam_statistics(d["triangles"], d["emitter"], d["points"], d["normals"], d["own"], closed=d["closed"],
                            neighbors=d["neighbors"], interior_boxes=d["interior"])
    print(f"{stats['seconds'].numel()} beams")


def run_dragon(size: str) -> None:
    """One vectorize call on the dragon in one beam (the first import and the mesh are
    outside the op that callgrind counts)."""
    import torch

    import torchvec
    from bench_vectorize import mesh_for, perspective

    torch.set_num_threads(1)
    vertices, faces = mesh_for(size)
    vis = torchvec.vectorize(torch.from_numpy(perspective(vertices, faces)))
    print(f"{faces.shape[0]} triangles, {len(vis)} polygons")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--size", type=int, default=64, help="image side of the render whose shading points are used")
    p.add_argument("--inputs", type=Path, default=None, help="saved inputs (from --save) instead of a render")
    p.add_argument("--save", type=Path, default=None, help="keep the collected inputs here")
    p.add_argument("--top", type=int, default=15, help="functions listed (inclusive instructions)")
    p.add_argument("--dragon", default=None, help="count torchvec.vectorize on the dragon of this bench_vectorize size")
    p.add_argument("--branches", action="store_true",
                   help="also count mispredicted branches (callgrind's branch model; about 1.5x slower)")
    p.add_argument("--run-pass", type=Path, default=None, help=argparse.SUPPRESS)  # the children under valgrind
    p.add_argument("--run-dragon", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.run_pass is not None:
        run_pass(args.run_pass)
        return
    if args.run_dragon is not None:
        run_dragon(args.run_dragon)
        return
    valgrind = shutil.which("valgrind")
    if valgrind is None:
        sys.exit("valgrind not found (Debian: apt-get install valgrind)")
    with tempfile.TemporaryDirectory() as tmp:
        if args.dragon is not None:
            from bench_vectorize import mesh_for

            mesh_for(args.dragon)  # build and cache derived meshes outside valgrind
            toggle, child = TOGGLE_DRAGON, ["--run-dragon", args.dragon]
        else:
            inputs = args.inputs
            if inputs is None:
                inputs = args.save or Path(tmp) / "inputs.pt"
                collect(args.size, inputs)
            toggle, child = TOGGLE, ["--run-pass", str(inputs)]
        out = Path(tmp) / "callgrind.out"
        env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=os.pathsep.join([str(ROOT), str(HERE)]))
        cmd = [valgrind, "--tool=callgrind", f"--callgrind-out-file={out}", f"--toggle-collect={toggle}",
               *(["--branch-sim=yes"] if args.branches else []), sys.executable, str(Path(__file__).resolve()), *child]
        done = subprocess.run(cmd, env=env, capture_output=True, text=True)
        if done.returncode != 0:
            sys.exit(done.stderr[-2000:])
        refs = [line for line in done.stderr.splitlines() if "refs:" in line]
        print(done.stdout.strip())
        what = "the vectorize op" if args.dragon is not None else "the beam pass"
        print(f"instructions in {what}:", refs[-1].split("refs:")[-1].strip() if refs else "?")
        if args.branches:
            # A simple model (no global history): real predictors miss fewer, but the
            # branches on geometry it misses are the ones they miss too.
            missed = [line for line in done.stderr.splitlines() if "Mispredicts:" in line]
            print(f"mispredicted branches in {what}:", missed[-1].split("Mispredicts:")[-1].strip() if missed else "?")
        annotate = shutil.which("callgrind_annotate")
        if annotate and args.top > 0:
            table = subprocess.run([annotate, "--inclusive=yes", str(out)], capture_output=True, text=True).stdout
            wrappers = ("shadow_beam_polygons_traced", "run_beams", "run_beam_once", "insert_all")  # the whole pass
            rows = [r for r in table.splitlines() if "csrc/core/" in r and "(" in r and not any(w in r for w in wrappers)]
            for r in rows[: args.top]:
                print(r[:160])


if __name__ == "__main__":
    main()
