"""`d3human build-blend RESULT --out scene.blend`: the add-on's scene, built headless."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from ..core.rig_kinds import DEFAULT_RIG, RIG_KINDS

HELP = "build the rigged, animated Blender scene of a result folder (needs bpy)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("result", help="result folder written by `d3human reconstruct`")
    parser.add_argument("--out", required=True, help="the .blend file to write")
    parser.add_argument("--preview", help="also render a Workbench PNG of frame 0 here")
    parser.add_argument("--name", default="reconstruction", help="collection name")
    parser.add_argument("--texture-size", type=int, default=1024,
                        help="albedo texture size baked from the input frames (0: none)")
    parser.add_argument("--detail", choices=("auto", "shape-keys", "mesh-cache"),
                        default="auto", help="the per-frame detail as shape keys (kept by "
                        "glTF and FBX) or a Mesh Cache reading a PC2 file; auto: shape keys "
                        "up to 300 frames")
    parser.add_argument("--triangles", type=int, default=0,
                        help="decimate the body and each garment to about N triangles "
                        "before baking the textures (game weight; 0: keep them)")
    parser.add_argument("--rig", choices=tuple(RIG_KINDS), default=DEFAULT_RIG,
                        help="the armature: " + "; ".join(
                            f"{kind.name}: {kind.description}" for kind in RIG_KINDS.values()))


def run(args) -> int:
    from ..core.errors import InputError
    from ..core.io.atomic import atomic_path
    from ..core.io.result import load_result

    try:
        import bpy
    except ImportError:
        raise InputError("build-blend needs Blender's Python module `bpy` (pip install "
                         "bpy==5.0.1) or run it inside Blender") from None
    from ..scene.build import build_scene, render_preview

    out = Path(args.out).resolve()
    if out.suffix != ".blend":
        raise InputError(f"{out}: the output must end in .blend")
    from ..core.geometry.decimate import check_triangles

    check_triangles(args.triangles)
    result = load_result(args.result)
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    # Textures and detail caches go beside the .blend (<out name>_d3human/<name>/), the
    # result folder is only read; saving makes their paths relative ('//').
    build_scene(result, name=args.name, texture_size=args.texture_size, blend_path=str(out),
                shape_keys={"auto": None, "shape-keys": True, "mesh-cache": False}[args.detail],
                rig=args.rig, triangles=args.triangles)
    with atomic_path(out) as tmp:
        bpy.ops.wm.save_as_mainfile(filepath=str(tmp), check_existing=False, copy=True)
        backup = Path(str(tmp) + "1")  # Blender backs up the (empty) temp file it replaced
        if backup.exists():
            os.unlink(backup)
    from ..core.io.report import printable

    print(f"wrote {printable(out)}")
    if args.preview:
        render_preview(str(Path(args.preview).resolve()))
        print(f"wrote {printable(args.preview)}")
    return 0
