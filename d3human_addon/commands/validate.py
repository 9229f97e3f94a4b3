"""`d3human validate SEQ`: check a sequence folder and print every problem found."""

from __future__ import annotations

import json
import sys

HELP = "check a sequence folder before reconstruction; non-zero exit on any error"


def add_arguments(parser) -> None:
    parser.add_argument("seq", metavar="SEQ", help="sequence folder to check")
    parser.add_argument("--json", action="store_true",
                        help="print the report as JSON (for scripts) instead of text")
    parser.add_argument("--quiet", action="store_true",
                        help="print errors only (text output)")


def run(args) -> int:
    from ..core.io.sequence import validate

    report = validate(args.seq)
    if args.json:
        print(json.dumps(report.to_dict(), indent=2))
    else:
        text = report.format_text()
        if args.quiet:
            lines = text.splitlines()
            text = "\n".join([lines[0]] + [line for line in lines[1:]
                                           if line.lstrip().startswith("error")])
        print(text, file=sys.stdout)
    return 0 if report.ok else 1
