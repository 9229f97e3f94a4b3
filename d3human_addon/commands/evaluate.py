"""`d3human eval RESULT --gt SEQ`: Chamfer distances of a result against synthetic ground truth."""

from __future__ import annotations

import argparse
import json
import sys

HELP = "score RESULT/frames/ against a synthetic sequence's ground truth (Chamfer, mm)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("result", metavar="RESULT",
                        help="folder whose frames/ holds cloth_NNNNNN.ply and body_NNNNNN.ply")
    parser.add_argument("--gt", required=True, metavar="SEQ",
                        help="synthetic sequence folder (with ground_truth/)")
    parser.add_argument("--align", nargs="?", const="similarity", default=None,
                        choices=("similarity", "depth"),
                        help="first align the result: 'similarity' (the default of a bare "
                             "--align: one ICP similarity on the first selected frame, for a "
                             "result in a world of its own) or 'depth' (one scale for the "
                             "clip about the camera centre, which one camera cannot see: for "
                             "a result in the sequence's world)")
    parser.add_argument("--frames", default=None,
                        help="frame subset: '0,3,5', '2-7' (inclusive) or '0:24:4' (slice)")
    parser.add_argument("--samples", type=int, default=100_000,
                        help="surface samples per mesh and direction (default 100000)")
    parser.add_argument("--seed", type=int, default=0, help="sampling seed")
    parser.add_argument("--no-baseline", action="store_true",
                        help="skip the body-model baseline (needs no body model then)")
    parser.add_argument("--per-frame", action="store_true",
                        help="include every frame's numbers in the printed JSON")
    parser.add_argument("--out", default=None, metavar="FILE",
                        help="also write the full JSON (per-frame numbers included) to FILE")


def run(args: argparse.Namespace) -> int:
    from ..core.eval.evaluate import evaluate
    from ..core.io.atomic import write_json

    report = evaluate(args.result, args.gt, align=args.align or False, frames=args.frames,
                      samples=args.samples, seed=args.seed, baseline=not args.no_baseline)
    if args.out:
        write_json(args.out, report)
    shown = report if args.per_frame else {k: v for k, v in report.items() if k != "per_frame"}
    json.dump(shown, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0
