"""UVs unwrapped in child processes (Build Scene's worker: xatlas holds the GIL) are the
ones unwrapped here; a cancel kills the children; a child that cannot run falls back."""

import logging
import sys
import time

import numpy as np
import pytest
import trimesh

from d3human_addon.core.render.texture import unwrap, unwrap_in_subprocesses
from d3human_addon.core.tasks import Cancelled


def meshes():
    return [(np.asarray(m.vertices), np.asarray(m.faces))
            for m in (trimesh.creation.icosphere(2), trimesh.creation.box())]


def test_children_give_the_uvs_unwrapped_here():
    pairs = meshes()
    got = unwrap_in_subprocesses(pairs)
    assert len(got) == len(pairs)
    for uvs, (verts, faces) in zip(got, pairs):
        assert uvs.dtype == np.float32 and np.array_equal(uvs, unwrap(verts, faces))


def test_cancel_kills_the_children_at_once():
    started = time.perf_counter()
    with pytest.raises(Cancelled, match="unwrapping UVs"):
        unwrap_in_subprocesses(meshes(), cancelled=lambda: True)
    assert time.perf_counter() - started < 5  # not waiting for the children to finish


@pytest.mark.parametrize("python", ["/nonexistent/python", sys.executable + "-missing",
                                    "false"], ids=["no-file", "no-such-python", "fails"])
def test_a_child_that_cannot_run_falls_back_to_unwrapping_here(monkeypatch, caplog, python):
    import shutil

    if python == "false":
        python = shutil.which("false") or pytest.skip("no `false` command")
    monkeypatch.setattr(sys, "executable", python)
    pairs = meshes()[:1]
    with caplog.at_level(logging.WARNING, logger="d3human"):
        (uvs,) = unwrap_in_subprocesses(pairs)
    assert np.array_equal(uvs, unwrap(*pairs[0]))
    assert "unwrapping here" in caplog.text
