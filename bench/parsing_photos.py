"""Clothing/body parsing of `d3human prepare` on real photographs, against hand-drawn labels.

Each photo of tests/data/parsing_photos.json is cropped to one person, prepared as a
two-frame video (`core.prepare.scoring.photo_video`: prepare needs two frames, both are
the photo; a replicated border, since prepare refuses a person touching the image border),
and its label map is scored inside the labelled polygons: the share of each garment's
pixels labelled clothing and of each patch of visible skin labelled body
(`photo_scores`). Prints a markdown table.

    .venv/bin/python bench/parsing_photos.py --photos DIR [--work DIR] [--draw DIR]

DIR holds the photos under the labels' file names, or wheels (*.whl) that hold them
(bus.jpg: `pip download --no-deps ultralytics==8.4.190 -d DIR`); docs/prepare.md, "Real
photographs", says where the others come from. `--draw` writes, per photo, the labels over
the photo (prepare's preview colours) beside the polygons (clothing red, skin green), to
check both by eye.

The issue's bar: >= 80% of each garment's pixels labelled clothing and >= 80% of the
visible skin labelled body.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

LABELS = ROOT / "tests" / "data" / "parsing_photos.json"
BAR = 0.8


def draw(rgb: np.ndarray, labels: np.ndarray, regions: dict, path: Path) -> None:
    from d3human_addon.core.prepare.overlays import LABEL_COLOURS

    left = (0.5 * rgb + 0.5 * LABEL_COLOURS[labels]).astype(np.uint8)
    right = rgb.copy()
    for label, mask in regions.values():
        right[mask] = (0.4 * right[mask] + 0.6 * np.array(
            [255, 0, 0] if label == 2 else [0, 255, 0])).astype(np.uint8)
    cv2.imwrite(str(path), cv2.cvtColor(np.concatenate([left, right], 1), cv2.COLOR_RGB2BGR))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--photos", required=True, type=Path)
    parser.add_argument("--work", type=Path, default=Path("/tmp/d3human_bench_photos"))
    parser.add_argument("--draw", type=Path, default=None)
    parser.add_argument("--only", default="", help="comma-separated photo names")
    args = parser.parse_args()

    from d3human_addon.core.prepare import PrepareSettings, prepare_sequence
    from d3human_addon.core.prepare.scoring import (photo_labels, photo_regions, photo_scores,
                                                     photo_video, read_photo)

    entries = json.loads(LABELS.read_text())["photos"]
    if args.only:
        entries = [e for e in entries if e["name"] in args.only.split(",")]
    args.work.mkdir(parents=True, exist_ok=True)
    if args.draw:
        args.draw.mkdir(parents=True, exist_ok=True)
    rows, seconds = [], []
    for entry in entries:
        x0, y0, x1, y1 = entry["crop"]
        rgb = np.ascontiguousarray(read_photo(args.photos, entry["file"])[y0:y1, x0:x1])
        video, out = args.work / f"{entry['name']}.avi", args.work / entry["name"]
        photo_video(rgb, video)
        tic = time.perf_counter()
        prepare_sequence(video, out, PrepareSettings(previews=False), overwrite=True)
        seconds.append(time.perf_counter() - tic)
        labels = photo_labels(out, rgb.shape[:2])
        regions = photo_regions(entry, rgb.shape[:2])
        scores = photo_scores(labels, regions)
        skin = [s for s in scores.values() if s["label"] == 1]
        pooled = sum(s["right"] * s["pixels"] for s in skin) / max(1, sum(s["pixels"]
                                                                           for s in skin))
        rows.append((entry, scores, pooled))
        print(json.dumps({"photo": entry["name"], **{n: round(s["right"], 3)
                                                      for n, s in scores.items()}}),
              file=sys.stderr, flush=True)
        if args.draw:
            draw(rgb, labels, regions, args.draw / f"{entry['name']}.png")

    print(f"\nprepare's parsing on real photographs (hand-drawn labels, "
          f"{LABELS.relative_to(ROOT)})\n")
    print("| photo | outfit | region | should be | labelled so | in the person mask | pixels |")
    print("|---|---|---|---|---|---|---|")
    for entry, scores, pooled in rows:
        for name, s in scores.items():
            print(f"| {entry['name']} | {entry['outfit']} | {name} | "
                  f"{'clothing' if s['label'] == 2 else 'body'} | {100 * s['right']:.1f}% | "
                  f"{100 * s['person']:.1f}% | {s['pixels']} |")
        print(f"| {entry['name']} | | all visible skin | body | {100 * pooled:.1f}% | | |")
    garments = [(e["name"], n, s["right"]) for e, sc, _ in rows for n, s in sc.items()
                if s["label"] == 2]
    worst = min(garments, key=lambda g: g[2])
    worst_skin = min(rows, key=lambda r: r[2])
    print(f"\ngarments at >= {100 * BAR:.0f}% clothing: {sum(g[2] >= BAR for g in garments)} "
          f"of {len(garments)} (worst: {worst[1]} of {worst[0]}, {100 * worst[2]:.1f}%); "
          f"photos with >= {100 * BAR:.0f}% of the skin body: "
          f"{sum(r[2] >= BAR for r in rows)} of {len(rows)} (worst: "
          f"{worst_skin[0]['name']}, {100 * worst_skin[2]:.1f}%); "
          f"prepare {np.mean(seconds):.0f} s per photo")
    return 0


if __name__ == "__main__":
    sys.exit(main())
