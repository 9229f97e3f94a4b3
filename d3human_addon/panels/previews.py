"""Thumbnails of result folders for the Result panel.

A panel redraws many times a second, so a folder's previews are listed at most once per
RELIST_S; a preview collection may load images while a panel draws.
"""

import os
import time

RELIST_S = 1.0
_clock = time.monotonic  # a module attribute, so tests can step it
# The loaded previews, keyed by file and modification time, so a newer preview of the same
# name is loaded again.
_previews = {"collection": None}
_listed = {}  # folder -> (when it was listed, its newest preview's path, its key) or Nones


def _newest(folder: str) -> tuple[str | None, str | None]:
    """(path, "<path>:<mtime>" key) of the newest overlay in `folder`/previews, or Nones;
    the folder is listed again only once RELIST_S has passed since its last listing."""
    import glob

    now = _clock()
    listed = _listed.get(folder)
    if listed is not None and now - listed[0] < RELIST_S:
        return listed[1:]
    try:
        images = [(os.path.getmtime(path), path) for path in
                  glob.glob(os.path.join(glob.escape(folder), "previews", "overlay_*.png"))]
    except OSError:  # a file removed while listing: none this time
        images = []
    newest, key = None, None
    if images:
        mtime, newest = max(images)
        key = f"{newest}:{mtime}"
    _listed[folder] = (now, newest, key)
    return newest, key


def result_preview(folder: str):
    """The newest preview image in `folder`/previews (a stage's overlay of the
    reconstruction on the input) as a loaded `ImagePreview`, None when there is none. A
    newer one replaces the folder's previous preview in the collection."""
    if not folder:
        return None
    old = _listed[folder][2] if folder in _listed else None
    path, key = _newest(folder)
    collection = _previews["collection"]
    if collection is not None and old is not None and old != key and old in collection \
            and all(listed[2] != old for listed in _listed.values()):
        del collection[old]
    if key is None:
        return None
    if collection is None:
        import bpy.utils.previews

        collection = _previews["collection"] = bpy.utils.previews.new()
    if key not in collection:
        collection.load(key, path, 'IMAGE')
    return collection[key]


def release_previews() -> None:
    if _previews["collection"] is not None:
        import bpy.utils.previews

        bpy.utils.previews.remove(_previews["collection"])
        _previews["collection"] = None
    _listed.clear()
