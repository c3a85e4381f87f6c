"""Batch smoother: this checkout against another revision of the code, side by side in one run.

    python benchmarks/bench_batch_versions.py [--base main] [--cameras 12 40] [--repeats 3] [--json]

The base revision is exported with ``git archive`` into a temporary folder; each measurement runs
``graphmocap.tools.bench.run_bench('batch', ...)`` in a fresh process (one per revision, alternating, so
both see the same machine state), without and with the marginal covariances, after an untimed
warm-up run in the same process (numba's kernels load from their cache, the base's compile once). It
prints the median wall-clock seconds (and the median CPU time of ``track_batch``, which a loaded machine
inflates less) of each revision for 10,000 frames, the time split
(init / graph / solve / marginals / output) of the median run, the translation RMSE, and the ratio
this/base. The base's ``run_bench`` must accept ``variant`` (any revision since the compressed factors).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: runs one benchmark in a process whose ``graphmocap`` is imported from ``tree`` (the empty string: this checkout)
RUNNER = r"""
import importlib.abc, importlib.util, json, sys
from importlib.machinery import PathFinder
tree, cams, cov, frames = sys.argv[1], int(sys.argv[2]), sys.argv[3] == "1", int(sys.argv[4])
if tree:
    where = {"graphmocap": tree + "/graphmocap", "graphmocap.factors": tree + "/factors",
             "graphmocap.configs": tree + "/configs"}

    class Tree(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name in where:
                return importlib.util.spec_from_file_location(
                    name, where[name] + "/__init__.py", submodule_search_locations=[where[name]])
            parent = name.rpartition(".")[0]
            return PathFinder.find_spec(name, path=[where[parent]]) if parent in where else None

    sys.meta_path.insert(0, Tree())
import time
import graphmocap.engine.batch as batch
from graphmocap.tools.bench import run_bench
cpu, track_batch = [], batch.track_batch

def timed(*a, **k):  # the process CPU time of track_batch, measured the same way for both revisions
    c = time.process_time()
    out = track_batch(*a, **k)
    cpu.append(time.process_time() - c)
    return out

batch.track_batch = timed
run_bench("batch", cameras=6, markers=4, frames=60, covariance=cov)  # warm-up (kernels), untimed
rep = run_bench("batch", cameras=cams, markers=6, frames=frames, covariance=cov)
rep["cpu_seconds"] = cpu[-1]
print(json.dumps(rep))
"""


def _export(rev: str, dest: Path) -> None:
    """``git archive rev`` unpacked into ``dest``."""
    tar = dest / "tree.tar"
    with tar.open("wb") as fh:
        subprocess.run(["git", "-C", str(ROOT), "archive", rev], stdout=fh, check=True)
    with tarfile.open(tar) as tf:
        tf.extractall(dest / "tree", filter="data")


def _run(tree: str, cams: int, cov: bool, frames: int) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", RUNNER, tree, str(cams), "1" if cov else "0", str(frames)],
        check=True,
        capture_output=True,
        text=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def _median_run(runs: list[dict]) -> dict:
    secs = [r["seconds"] for r in runs]
    return runs[secs.index(statistics.median_low(secs))]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--base", default="main", help="git revision to compare with (default: main)")
    p.add_argument("--cameras", type=int, nargs="+", default=[12, 40])
    p.add_argument("--frames", type=int, default=10000)
    p.add_argument("--repeats", type=int, default=3, help="runs per revision and setting (median reported)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory(prefix="gm-base-") as tmp:
        _export(args.base, Path(tmp))
        base_tree = str(Path(tmp) / "tree")
        for cams in args.cameras:
            for cov in (False, True):
                runs: dict[str, list[dict]] = {"base": [], "this": []}
                for _ in range(args.repeats):
                    runs["base"].append(_run(base_tree, cams, cov, args.frames))
                    runs["this"].append(_run("", cams, cov, args.frames))
                row = {"cameras": cams, "covariance": cov, "base": args.base}
                print(f"\n{cams} cameras x 6 markers, {args.frames} frames{', marginals' if cov else ''}:")
                for name in ("base", "this"):
                    r = _median_run(runs[name])
                    sp = r["split_s"]
                    cpu = statistics.median(x["cpu_seconds"] for x in runs[name])
                    print(
                        f"  {name:<5} {r['seconds']:6.2f} s (median of {args.repeats}: "
                        + ", ".join(f"{x['seconds']:.2f}" for x in runs[name])
                        + f"; CPU {cpu:.2f} s) | init {sp['init']:.2f} graph {sp['graph']:.2f} solve {sp['solve']:.2f} "
                        f"marginals {sp['marginals']:.2f} output {sp['output']:.2f} s | RMSE {r['rmse_translation_mm']:.5f} mm"
                    )
                    row[name] = r
                    row[f"{name}_seconds"] = [x["seconds"] for x in runs[name]]
                    row[f"{name}_cpu_seconds"] = cpu
                print(
                    f"  ratio this/base: {row['this']['seconds'] / row['base']['seconds']:.2f} wall-clock, "
                    f"{row['this_cpu_seconds'] / row['base_cpu_seconds']:.2f} CPU"
                )
                rows.append(row)
    if args.json:
        print(json.dumps(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
