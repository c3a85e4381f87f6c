"""``graphmocap calibrate``: paired calibration (``--readings RAW --points POINTS``) or self-calibration (``TAKE --rig``).

* ``graphmocap calibrate --readings RAW --points POINTS [--readings .. --points ..] --out RIG.yaml
  [--distortion k1,curve] [--report R.json]``: projective sensors fitted to known 3D points;
* ``graphmocap calibrate TAKE --rig INITIAL.yaml --out RIG.yaml [--refine pose,intrinsics,distortion]
  [--fix CAMERA,...] [--body NAME] [--report R.json]``: bundle adjustment of the rig over a take of a known body;
  with a Lighthouse rig (``kind: lighthouse``) it refines one pose per station (``--refine pose``; ``--init``,
  ``--passes``);
* ``graphmocap calibrate TAKE --apply REFINED.yaml [--out NEW_TAKE]``: put the refined station poses into a
  Lighthouse take's rig.yaml (in place, or in a copy of the take).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from graphmocap.cli.common import CliError

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``graphmocap calibrate`` to the subcommands."""
    p = sub.add_parser("calibrate", help="calibrate cameras: paired (3D points + readings) or self-calibration")
    p.add_argument("take", nargs="?", help="take folder for self-calibration (with --rig)")
    p.add_argument("--readings", action="append", default=[], help="NDI raw file or readings take (repeatable)")
    p.add_argument("--points", action="append", default=[], help="NDI 3D file or C3D of the same trial (repeatable)")
    p.add_argument("--distortion", default="", help="paired: distortion terms to fit, e.g. k1,curve")
    p.add_argument("--rig", help="self-calibration: the initial rig.yaml")
    p.add_argument("--refine", default="pose,intrinsics", help="self-calibration: pose,intrinsics,distortion")
    p.add_argument("--fix", default="", help="self-calibration: camera IDs held fixed (gauge), e.g. 0,1,2,3")
    p.add_argument("--body", help="self-calibration: the body to use (default: the take's first)")
    p.add_argument("--frame-step", type=int, default=1, help="self-calibration: use every k-th frame")
    p.add_argument(
        "--init", default="batch", help="Lighthouse: method of the initial track (batch, fixed-lag, baseline)"
    )
    p.add_argument("--passes", type=int, default=1, help="Lighthouse: track → refine passes (re-track in between)")
    p.add_argument("--apply", help="put the station poses of this refined rig.yaml into TAKE's rig.yaml")
    p.add_argument("--out", help="rig.yaml to write (with --apply: a new take folder; default: TAKE in place)")
    p.add_argument("--report", help="also write the report as JSON to this file")
    p.set_defaults(func=run)


def _split(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def _lighthouse_options(args: argparse.Namespace) -> dict:
    """``--init``/``--passes`` for a Lighthouse rig (refused otherwise when not at their defaults)."""
    from graphmocap.io.schema import read_rig
    from graphmocap.tools.calibrate import is_lighthouse_rig

    rig, _ = read_rig(args.rig, display=str(args.rig))
    if is_lighthouse_rig(rig):
        if args.init not in ("batch", "fixed-lag", "baseline"):
            raise CliError(f"--init must be batch, fixed-lag or baseline, got {args.init!r}")
        if args.passes < 1:
            raise CliError(f"--passes must be >= 1, got {args.passes}")
        return {"init": args.init, "passes": args.passes}
    if args.init != "batch" or args.passes != 1:
        raise CliError("--init and --passes apply to Lighthouse rigs only")
    return {}


def run(args: argparse.Namespace) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    if args.readings or args.points:
        if args.take or args.rig:
            raise CliError("give either --readings/--points (paired) or TAKE --rig (self-calibration), not both")
        from graphmocap.tools.calibrate import calibrate_paired_files

        cal = calibrate_paired_files(
            args.readings, args.points, args.out, distortion=_split(args.distortion), report=args.report
        )
        for line in cal.lines():
            print(line)
        print(f"wrote {args.out} ({len(cal.fits)} projective sensors, {cal.seconds:.2f} s)")
        return 0
    if args.apply:
        if not args.take or args.rig:
            raise CliError("--apply REFINED.yaml needs TAKE (and no --rig)")
        from graphmocap.tools.calibrate import apply_rig_files

        try:
            target = apply_rig_files(args.take, args.apply, args.out)
        except ValueError as exc:
            raise CliError(str(exc)) from None
        print(f"wrote {Path(target) / 'rig.yaml'} (station poses of {args.apply})")
        return 0
    if not (args.take and args.rig):
        raise CliError("self-calibration needs TAKE and --rig INITIAL.yaml (or give --readings and --points)")
    if not args.out:
        raise CliError("--out RIG.yaml is required")
    from graphmocap.tools.calibrate import self_calibrate_files

    try:
        fix = [int(t) for t in _split(args.fix)]
    except ValueError:
        raise CliError(f"--fix takes camera IDs, got {args.fix!r}") from None
    res = self_calibrate_files(
        args.take,
        args.rig,
        args.out,
        refine=_split(args.refine),
        fix=fix,
        body=args.body,
        frame_step=args.frame_step,
        **_lighthouse_options(args),
    )
    for line in res.lines():
        print(line)
    if args.report:
        Path(args.report).write_text(json.dumps(res.to_json(), indent=1, allow_nan=True), encoding="utf-8")
    print(f"wrote {args.out}", file=sys.stdout)
    return 0
