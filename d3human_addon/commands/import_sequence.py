"""`d3human import SRC --out SEQ --kind KIND`: bring outside data into a sequence folder.

    d3human import clip.mp4 --out SEQ --kind video --frames 0:100:2 --resolution 512 --fov 60
    d3human import sam2_out/ --out SEQ --kind masks     # masks_full/, masks_cloth/, masks_body/
    d3human import sapiens/ --out SEQ --kind normals --space camera
    d3human import calib.json --out SEQ --kind camera-json
    d3human import fit.npz --out SEQ --kind motion
    d3human import female-3-casual/ --out SEQ --kind release

video, images and release create SEQ; the other kinds add one part to an existing SEQ.
"""

from __future__ import annotations

from pathlib import Path

HELP = "import a video, images, masks, normals, cameras, motion or the authors' release layout"

NEW_KINDS = ("video", "images", "release")
PART_KINDS = ("masks", "labels", "normals", "camera-json", "motion")
KINDS = NEW_KINDS + PART_KINDS


def add_arguments(parser) -> None:
    parser.add_argument("src", metavar="SRC", help="video file, folder, JSON or .npz to import")
    parser.add_argument("--out", required=True, metavar="SEQ", help="sequence folder")
    parser.add_argument("--kind", choices=KINDS,
                        help="what SRC is (guessed from SRC when left out and unambiguous)")
    parser.add_argument("--frames", metavar="START:STOP:STEP",
                        help="source frames to take, Python-slice style (stop exclusive)")
    parser.add_argument("--resolution", type=int, metavar="PX",
                        help="video/images/release: longer image side in pixels (aspect kept, "
                             "K scaled)")
    parser.add_argument("--fps", type=float, help="frame rate to record (default: the video's, "
                                                  "else 30)")
    parser.add_argument("--fov", type=float, default=None, metavar="DEG",
                        help="video/images: assumed field of view across the longer side for "
                             "the uncalibrated camera (default 60)")
    parser.add_argument("--body-model", choices=("anny", "smpl", "smplx"), default="anny",
                        help="video/images: body model to record until motion is imported")
    parser.add_argument("--full", metavar="DIR", help="masks: full-person mask folder")
    parser.add_argument("--cloth", metavar="DIR", help="masks: clothing mask folder")
    parser.add_argument("--body", metavar="DIR", help="masks: visible-body mask folder")
    parser.add_argument("--space", choices=("camera", "world"), default="camera",
                        help="normals: space of the normal maps (world needs camera.json)")
    parser.add_argument("--axes", choices=("opencv", "opengl"), default=None,
                        help="normals/release: camera axes of camera-space normals "
                             "(default opencv; opengl for release)")
    parser.add_argument("--gender", choices=("neutral", "male", "female"),
                        help="release: SMPL-X gender (default from the folder name)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an existing SEQ (new kinds) or part (other kinds)")


def guess_kind(src: Path, out: Path) -> str:
    """The import kind implied by SRC, or InputError asking for --kind."""
    from ..core.errors import InputError
    from ..core.io.importers import VIDEO_SUFFIXES
    from ..core.io.masks_import import MASK_FOLDER_NAMES

    if src.is_file():
        suffix = src.suffix.lower()
        if suffix in VIDEO_SUFFIXES:
            return "video"
        if suffix == ".json":
            return "camera-json"
        if suffix == ".npz":
            return "motion"
    elif src.is_dir():
        if (src / "smplx" / "merged_smplx.npz").is_file():
            return "release"
        if any((src / n).is_dir() for n in MASK_FOLDER_NAMES["cloth"]):
            return "masks"
        if not out.exists():
            return "images"
    raise InputError(f"{src}: cannot tell what to import; pass --kind "
                     f"({', '.join(KINDS)})")


def run(args) -> int:
    from ..core.errors import InputError
    from ..core.io import importers as imp
    from ..core.io.report import printable
    from ..core.io.sequence import validate

    src, out = Path(args.src), Path(args.out)
    if not src.exists():
        raise InputError(f"{src}: not found")
    kind = args.kind or guess_kind(src, out)
    frames = imp.FrameRange.parse(args.frames)
    if kind not in NEW_KINDS and (args.resolution or args.fov or args.fps):
        raise InputError(f"--resolution, --fov and --fps apply to new sequences "
                         f"({', '.join(NEW_KINDS)}), not to --kind {kind}")
    if kind == "release" and args.fov:
        raise InputError("--fov is for uncalibrated video/images; the release has cameras")
    common = {"frames": frames, "overwrite": args.overwrite}
    fov = imp.DEFAULT_FOV_DEG if args.fov is None else args.fov
    if kind == "video":
        written = imp.import_video(src, out, resolution=args.resolution, fps=args.fps, fov=fov,
                                   body_model=args.body_model, **common)
    elif kind == "images":
        written = imp.import_images(src, out, resolution=args.resolution, fps=args.fps, fov=fov,
                                    body_model=args.body_model, **common)
    elif kind == "release":
        written = imp.import_release(src, out, resolution=args.resolution, fps=args.fps or 30.0,
                                     gender=args.gender, normal_axes=args.axes or "opengl",
                                     **common)
    elif kind == "masks":
        try:  # sub-folders of SRC by their usual names; --full/--cloth/--body override
            found = imp.find_mask_folders(src)
        except InputError:
            if not (args.cloth and args.body):
                raise
            found = {}
        written = imp.import_masks(out, full=args.full or found.get("full"),
                                   cloth=args.cloth or found["cloth"],
                                   body=args.body or found["body"], **common)
    elif kind == "labels":
        written = imp.import_labels(out, src, **common)
    elif kind == "normals":
        written = imp.import_normals(out, src, space=args.space, axes=args.axes or "opencv",
                                     **common)
    elif kind == "camera-json":
        written = imp.import_camera_json(out, src, **common)
    else:
        written = imp.import_motion(out, src, **common)

    report = validate(out)
    print(f"imported {kind} from {printable(src)} -> {printable(written)}")
    if report.ok:
        print(f"{printable(out)}: complete and valid ({report.frames} frames, "
              f"{report.width}x{report.height})")
    else:
        missing = sorted({p.file for p in report.errors
                          if p.message == "folder missing" or p.message.startswith("file missing")})
        print(f"{printable(out)}: {len(report.errors)} problem(s) left"
              + (f", still missing: {printable(', '.join(missing))}" if missing else "")
              + f" (see `d3human validate {printable(out)}`)")
    return 0
