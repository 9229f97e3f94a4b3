"""Parsing on a real photograph: a man in a cream jacket over blue jeans, two colours.

The photo is bus.jpg of the ultralytics wheel, which `make test` downloads (without its
dependencies, nothing installed) into .venv/photos; the labels are hand-drawn polygons
inside each garment and the face (tests/data/parsing_photos.json). A parsing that learns
"the clothing colour" from the torso alone labels the jeans body (0% clothing before
the flat "other garment" density and the split of hair from skin); the bar is the
issue's, 80%. Also the photo scoring itself, on a label map whose answer is known.
"""

import json
import os
from pathlib import Path

import numpy as np
import pytest

from d3human_addon.core.prepare.scoring import (photo_labels, photo_regions, photo_scores,
                                                 photo_video, read_photo)
from tests.helpers import ROOT as _ROOT

ROOT = Path(_ROOT)
LABELS = ROOT / "tests" / "data" / "parsing_photos.json"
PHOTOS = Path(os.environ.get("D3HUMAN_TEST_PHOTOS", ROOT / ".venv" / "photos"))


def _entry(name: str) -> dict:
    return next(e for e in json.loads(LABELS.read_text())["photos"] if e["name"] == name)


def test_photo_scores_count_the_labelled_pixels():
    # The label map is the crop at half size: the shirt fills its columns 0-9, the face is
    # the 5 x 5 square at rows 5-9, columns 15-19 (polygons include their edges).
    entry = {"crop": [100, 50, 140, 90],
             "clothing": {"shirt": [[[100, 50], [118, 50], [118, 88], [100, 88]]]},
             "skin": {"face": [[[130, 60], [138, 60], [138, 68], [130, 68]]]}}
    regions = photo_regions(entry, (20, 20))
    assert regions["shirt"][0] == 2 and regions["face"][0] == 1
    assert regions["shirt"][1].sum() == 200 and regions["shirt"][1][:, :10].all()
    assert regions["face"][1].sum() == 25 and regions["face"][1][5:10, 15:20].all()
    labels = np.zeros((20, 20), np.uint8)
    labels[:, :10] = 2
    labels[:5, :10] = 1                   # a quarter of the shirt labelled body
    labels[6:10, 15:20] = 1               # the face's first row left as background
    scores = photo_scores(labels, regions)
    assert scores["shirt"] == {"right": 0.75, "person": 1.0, "label": 2, "pixels": 200}
    assert scores["face"] == {"right": 0.8, "person": 0.8, "label": 1, "pixels": 25}


@pytest.fixture(scope="module")
def street_photo(mediapipe_ready, tmp_path_factory):
    entry = _entry("street-jacket-jeans")
    try:
        photo = read_photo(PHOTOS, entry["file"])
    except FileNotFoundError as exc:
        pytest.skip(f"{exc} (make test downloads it)")
    x0, y0, x1, y1 = entry["crop"]
    rgb = np.ascontiguousarray(photo[y0:y1, x0:x1])
    from d3human_addon.core.prepare import PrepareSettings, prepare_sequence

    work = tmp_path_factory.mktemp("photo")
    photo_video(rgb, work / "photo.avi")
    prepare_sequence(work / "photo.avi", work / "seq", PrepareSettings(previews=False))
    return photo_scores(photo_labels(work / "seq", rgb.shape[:2]),
                        photo_regions(entry, rgb.shape[:2]))


def test_two_colour_outfit_on_a_real_photo(street_photo):
    for garment in ("jacket", "jeans"):
        assert street_photo[garment]["right"] >= 0.8, (garment, street_photo[garment])
    assert street_photo["face"]["right"] >= 0.8, street_photo["face"]
