"""`d3human reconstruct SEQ --out RESULT`: run the reconstruction stages with a progress bar.

Validation runs first; a bad folder fails before any optimization. Ctrl-C cancels after the
current step and keeps a checkpoint; running the same command again resumes from it.
"""

from __future__ import annotations

import argparse
import sys
import time

HELP = "reconstruct clothing and body templates from a sequence folder (writes RESULT)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sequence", metavar="SEQ", help="sequence folder")
    parser.add_argument("--out", required=True, metavar="RESULT", help="result folder")
    parser.add_argument("--profile", default="quick", help="quick | standard | high")
    parser.add_argument("--device", default="auto", help="auto | cpu | cuda")
    parser.add_argument("--stages", default="template,detail",
                        help="comma-separated: template (stage 1), detail (stage 2)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a setting of the profile, e.g. steps=200, "
                             "grid.cell=0.03 or detail.steps=100 (repeatable)")
    parser.add_argument("--checkpoint-every", type=int, default=100, metavar="STEPS")
    parser.add_argument("--body-model-path", default=None,
                        help="SMPL/SMPL-X model file (or a folder of them) for sequences "
                             "that use those models")
    parser.add_argument("--perceptual-weights", default=None, metavar="FILE_OR_FOLDER",
                        help="MobileNetV2 weights for stage 2's perceptual normal loss, when "
                             "neither the torch hub cache nor the weights package has them")
    parser.add_argument("--cache-dir", default=None, metavar="FOLDER",
                        help="d3human's cache folder; tet grids go in its tetgrids/ "
                             "(default ~/.cache/d3human)")
    parser.add_argument("--threads", type=int, default=0,
                        help="CPU threads for torch (0: torch's default)")
    parser.add_argument("--overwrite", action="store_true",
                        help="start over: remove RESULT's finished stages and checkpoints "
                             "(only a folder d3human wrote) instead of resuming")


def _progress_bar(enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=0, unit="step", dynamic_ncols=True, file=sys.stderr)


def _follow(job, bar, quiet_every: float = 30.0) -> None:
    """Show the job's events until it ends (tqdm on a terminal, a line now and then else)."""
    last_line = 0.0
    while True:
        for event in job.drain():
            if event.kind == "progress":
                if bar is not None:
                    if bar.total != event.total:
                        bar.reset(total=event.total)
                        bar.set_description(event.stage)
                    bar.n = event.step
                    bar.set_postfix(loss=f"{event.losses.get('total', float('nan')):.4g}",
                                    refresh=False)
                    bar.refresh()
                elif time.monotonic() - last_line > quiet_every or event.step == event.total:
                    last_line = time.monotonic()
                    eta = f", eta {event.eta_s:.0f} s" if event.eta_s is not None else ""
                    print(f"{event.stage}: step {event.step}/{event.total}, loss "
                          f"{event.losses.get('total', float('nan')):.4g}{eta}", flush=True)
            elif event.kind == "stage_done":
                print(f"{event.stage}: done{' (' + event.message + ')' if event.message else ''}",
                      file=sys.stderr, flush=True)
        if not job.running:
            return
        time.sleep(0.1)


def run(args) -> int:
    import torch

    from ..core.config import merge_overrides
    from ..core.recon.request import ReconstructRequest, make_job

    if args.threads > 0:
        torch.set_num_threads(args.threads)
    job = make_job(ReconstructRequest(
        sequence=args.sequence, out=args.out, profile=args.profile, stages=args.stages,
        overrides=merge_overrides(args.set), device=args.device,
        body_model_path=args.body_model_path, perceptual_weights=args.perceptual_weights,
        cache_dir=args.cache_dir, checkpoint_every=args.checkpoint_every,
        overwrite=args.overwrite))
    bar = _progress_bar(sys.stderr.isatty())
    job.start()
    try:
        _follow(job, bar)
    except KeyboardInterrupt:
        job.cancel()
        print("\ncancelling after the current step ...", file=sys.stderr, flush=True)
        job.wait()
    finally:
        if bar is not None:
            bar.close()
    from ..core.io.report import printable

    if job.error is not None:
        from ..core.errors import D3HumanError
        from ..core.tasks import Cancelled

        if isinstance(job.error, Cancelled):
            print(f"d3human reconstruct: {printable(job.error)}; run the same command to resume",
                  file=sys.stderr)
            return 130
        if isinstance(job.error, D3HumanError):
            raise job.error
        import traceback

        detail = "".join(traceback.format_exception(job.error))
        print(f"d3human reconstruct: internal error\n{detail}", file=sys.stderr)
        return 1
    print(f"result: {printable(args.out)}")
    return 0
