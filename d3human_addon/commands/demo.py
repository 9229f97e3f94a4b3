"""`d3human demo`: the main job on the embedded default, end to end.

synthetic sequence -> reconstruction -> .blend -> preview render, under one folder.
Steps whose command is not built yet are listed and skipped.
"""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "run the whole pipeline on a built-in synthetic sequence (writes under --out)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="demo", help="output folder (default: demo)")
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--resolution", type=int, default=256)
    parser.add_argument("--profile", default="quick")


def steps(args) -> list[tuple[str, list[str], Path]]:
    out = Path(args.out)
    seq, result = out / "sequence", out / "result"
    return [
        ("synth", ["synth", str(seq), "--garment", "tshirt-shorts", "--frames",
                   str(args.frames), "--resolution", str(args.resolution), "--overwrite"],
         seq),
        ("reconstruct", ["reconstruct", str(seq), "--out", str(result), "--profile",
                         args.profile], result),
        ("eval", ["eval", str(result), "--gt", str(seq)], result),
        ("build-blend", ["build-blend", str(result), "--out", str(out / "scene.blend"),
                         "--preview", str(out / "preview.png")], out / "scene.blend"),
    ]


def run(args) -> int:
    from .. import cli

    missing = [name for name, _, _ in steps(args)
               if cli._load(cli.COMMANDS[name]) is None]
    done = []
    for name, argv, output in steps(args):
        if name in missing:
            continue
        print(f"== d3human {' '.join(argv)}", flush=True)
        code = cli.main(argv)
        if code != 0:
            print(f"demo: step '{name}' failed (exit {code})")
            return code
        done.append((name, output))
    for name, output in done:
        print(f"demo: {name:12s} -> {output}")
    if missing:
        print("demo: not built yet in this version: " + ", ".join(missing)
              + " (see the status table in README.md)")
    return 0
