"""`d3human export RESULT --format FORMAT --out FILE [--max-influences 4|8]`: the add-on's
scene, exported as glb, fbx, abc or an engine preset (unity_fbx, unreal_fbx, gltf_yup)."""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from ..core.export_formats import EXPORT_FORMATS, INFLUENCE_CHOICES

HELP = "export the rigged, animated reconstruction of a result folder (needs bpy)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("result", metavar="RESULT",
                        help="result folder written by `d3human reconstruct`")
    parser.add_argument("--format", required=True, choices=tuple(EXPORT_FORMATS),
                        help="; ".join(f"{f.name}: {f.description}"
                                       for f in EXPORT_FORMATS.values()))
    parser.add_argument("--out", required=True, metavar="FILE",
                        help="the file to write, ending in the format's extension")
    parser.add_argument("--max-influences", type=int, choices=INFLUENCE_CHOICES,
                        help="bone weights kept per vertex by an engine preset (the largest, "
                        "renormalised); default: the preset's own ("
                        + ", ".join(f"{f.name} {f.preset.max_influences}"
                                    for f in EXPORT_FORMATS.values() if f.preset) + ")")
    parser.add_argument("--texture-size", type=int, default=1024,
                        help="albedo texture size baked from the input frames (0: none)")


def run(args) -> int:
    from ..core.errors import InputError
    from ..core.export_formats import influence_limit
    from ..core.io.atomic import atomic_path
    from ..core.io.result import load_result

    fmt = EXPORT_FORMATS[args.format]
    out = Path(args.out).resolve()
    if out.suffix.lower() != fmt.extension:
        raise InputError(f"{out}: a {fmt.name} export must end in {fmt.extension}")
    limit = influence_limit(fmt, args.max_influences, out)
    result = load_result(args.result)
    try:
        import bpy
    except ImportError:
        raise InputError("export needs Blender's Python module `bpy` (pip install "
                         "bpy==5.0.1) or run it inside Blender") from None
    from ..scene.build import build_scene, reconstruction_parts
    from ..scene.export import export_reconstruction

    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    # The detail caches and baked textures are only read while exporting: the file
    # embeds what it needs, so they go to a folder that is removed afterwards.
    with tempfile.TemporaryDirectory(prefix="d3human-export-") as cache_dir:
        built = build_scene(result, name="reconstruction", cache_dir=cache_dir,
                            with_camera=False, texture_size=args.texture_size)
        with atomic_path(out) as tmp:
            export_reconstruction(reconstruction_parts(built.collection), fmt.name, str(tmp),
                                  max_influences=limit)
    from ..core.io.report import printable

    print(f"wrote {printable(out)}")
    return 0
