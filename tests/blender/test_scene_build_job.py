"""Build Scene as a background job: progress, cancel, objects made on the main thread once
the data is ready, caches beside the .blend and nothing written into the result folder."""

import ast
import contextlib
import os
import sys
import time
from pathlib import Path

import bpy
import numpy as np
import pytest

from d3human_addon import cli
from d3human_addon.core.io.atomic import save_npz
from d3human_addon.core.io.result import load_result
from d3human_addon.core.tasks import Cancelled
from d3human_addon.scene import build_job
from d3human_addon.scene.build_job import BuildJob, prepare_build
from tests.blender.conftest import make_gt_result

FRAMES = 2


@pytest.fixture(scope="module")
def result_dir(tmp_path_factory):
    """A ground-truth result with per-frame detail (so there are caches to write)."""
    result = make_gt_result(tmp_path_factory.mktemp("job"), FRAMES)
    offsets = np.random.default_rng(4).normal(scale=0.002, size=(FRAMES, len(
        result.body_verts), 3))
    save_npz(result.path / "detail.npz", body_offsets=offsets.astype(np.float32))
    return result.path


def snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): (p.is_dir(), p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*"))}


@contextlib.contextmanager
def read_only(folder: Path):
    """The folder and its subfolders without write permission. Yields whether that holds
    (it does not for root, who writes anyway: then only the snapshot says nothing was
    written)."""
    folders = [folder, *(p for p in folder.rglob("*") if p.is_dir())]
    for path in folders:
        path.chmod(0o555)
    try:
        yield not os.access(folder, os.W_OK)
    finally:
        for path in folders:
            path.chmod(0o755)


def reconstructions():
    return [c for c in bpy.data.collections
            if any(o.get("d3human_role") == "armature" for o in c.objects)]


@pytest.fixture
def threaded(addon_module, monkeypatch):
    """The operators' jobs run in a thread as in the interface (under -b they would run at
    once); the test drives the poller the timer would call. Yields the module."""
    reconstruct = sys.modules[addon_module + ".operators.reconstruct"]
    start = reconstruct.start_job
    monkeypatch.setattr(reconstruct, "start_job", lambda job, scene=None, on_done=None:
                        start(job, scene, synchronous=False, on_done=on_done))
    yield reconstruct
    job = reconstruct.running_job()
    if job is not None:
        job.cancel()
        job.wait(30)
        reconstruct.poll_job()
    if bpy.app.timers.is_registered(reconstruct.poll_job):
        bpy.app.timers.unregister(reconstruct.poll_job)


def drive(reconstruct, timeout=120.0, messages=None):
    """Call the poller until the job is over; the (step, total, message) it showed. The
    panel shows only the latest of the events between two polls: `messages` (a list), if
    given, gets every progress event's message as the poller drains it."""
    settings, seen = bpy.context.scene.d3human, []
    job = reconstruct.running_job()
    if messages is not None and job is not None:
        drain = job.drain

        def recorded():
            events = drain()
            messages.extend(e.message for e in events if e.kind == "progress")
            return events

        job.drain = recorded
    deadline = time.time() + timeout
    while True:
        running = reconstruct.poll_job() is not None
        seen.append((settings.job_step, settings.job_total, settings.job_losses))
        if not running:
            return seen
        assert time.time() < deadline, "the build job did not finish"
        time.sleep(0.02)


def test_build_runs_in_the_background_and_caches_go_beside_the_blend(
        threaded, saved_blend, result_dir):
    blend = saved_blend
    settings = bpy.context.scene.d3human
    settings.result_dir, settings.texture_size = str(result_dir), "256"
    before = snapshot(result_dir)
    with read_only(result_dir):
        assert bpy.ops.d3human.build_scene(detail='MESH_CACHE') == {'FINISHED'}
        assert threaded.running_job() is not None and settings.job_running
        # The objects come on the main thread, from the poller, once the data is ready.
        assert not reconstructions()
        assert not bpy.ops.d3human.build_scene.poll()  # one job at a time
        drained = []
        seen = drive(threaded, messages=drained)
    assert snapshot(result_dir) == before  # the result folder is only read
    assert not settings.job_running and settings.job_status.startswith("built"), \
        (settings.job_status, settings.job_error)
    steps = [s for s, _, _ in seen]
    assert steps == sorted(steps) and seen[-1][0] == seen[-1][1] > 3
    assert {"unwrapping UVs", "body texture, frame 1/2", "garment texture, frame 2/2"} <= \
        set(drained), drained

    (collection,) = reconstructions()
    cache = blend.parent / "scene_d3human" / collection.name
    body = next(o for o in collection.objects if o.get("d3human_role") == "body")
    (modifier,) = [m for m in body.modifiers if m.type == 'MESH_CACHE']
    assert modifier.filepath == f"//scene_d3human/{collection.name}/{body.name}.pc2"
    images = [n.image for o in collection.objects if o.type == 'MESH'
              for n in o.active_material.node_tree.nodes if n.type == 'TEX_IMAGE']
    assert images and all(i.filepath.startswith(f"//scene_d3human/{collection.name}/")
                          for i in images)
    assert all(os.path.isfile(bpy.path.abspath(i.filepath)) for i in images)
    assert sorted(p.name for p in cache.iterdir()) == sorted(
        [f"{body.name}.pc2", f"{collection.name}_body_albedo.png",
         f"{collection.name}_cloth_albedo.png"])


def test_cancel_builds_nothing_and_leaves_no_files(threaded, clean_scene, result_dir):
    reconstruct = threaded
    start = reconstruct.start_job
    jobs = []

    def cancelled_at_once(job, scene=None, on_done=None):
        jobs.append(job)
        job.cancel()
        start(job, scene, on_done=on_done)

    reconstruct.start_job = cancelled_at_once
    settings = bpy.context.scene.d3human
    settings.result_dir, settings.texture_size = str(result_dir), "0"
    assert bpy.ops.d3human.build_scene() == {'FINISHED'}
    drive(reconstruct)
    assert settings.job_status == "cancelled: nothing was built", settings.job_status
    assert not reconstructions() and not os.path.exists(jobs[0].cache_dir)


class CancelledWhileBaking(BuildJob):
    def _step(self, message):
        if message.startswith("body texture"):
            self.cancel()
        super()._step(message)


def test_a_stopped_build_removes_what_it_wrote(result_dir, tmp_path, monkeypatch):
    job = CancelledWhileBaking(str(result_dir), "gt", str(tmp_path / "new" / "cancelled"),
                               texture_size=32, unwrap_in_subprocesses=False)
    with pytest.raises(Cancelled, match="nothing was built"):
        job.run()
    assert job.prepared is None and not (tmp_path / "new").exists()
    kinds = [e.kind for e in job.drain()]
    assert kinds[0] == "started" and kinds[-1] == "cancelled" and "done" not in kinds

    # A failure after some files were written (the textures, then a PC2) removes them.
    from d3human_addon.core.io import pc2

    def failing(path, frames, **kw):
        raise OSError(f"{path}: disk full")

    monkeypatch.setattr(pc2, "write_pc2", failing)
    (tmp_path / "kept").mkdir()
    (tmp_path / "kept" / "mine.txt").write_text("not the build's")
    with pytest.raises(OSError, match="disk full"):
        prepare_build(load_result(result_dir), "gt", str(tmp_path / "kept"),
                      texture_size=32, shape_keys=False)
    assert [p.name for p in (tmp_path / "kept").iterdir()] == ["mine.txt"]


def test_unsaved_blend_caches_go_to_a_user_folder_it_reports(addon_module, clean_scene,
                                                             result_dir):
    assert not bpy.data.filepath
    settings = bpy.context.scene.d3human
    settings.result_dir, settings.texture_size = str(result_dir), "0"
    before = snapshot(result_dir)
    with read_only(result_dir):
        assert bpy.ops.d3human.build_scene(detail='MESH_CACHE') == {'FINISHED'}
    assert snapshot(result_dir) == before
    (collection,) = reconstructions()
    body = next(o for o in collection.objects if o.get("d3human_role") == "body")
    path = body.modifiers[0].filepath
    assert os.path.isabs(path) and os.path.isfile(path)
    assert f"textures and caches in {os.path.dirname(path)}" in settings.job_status
    assert "unsaved_builds" in path


def test_unsaved_blend_caches_go_under_the_cache_folder_preference(addon_module, clean_scene,
                                                                   result_dir, tmp_path):
    prefs = bpy.context.preferences.addons[addon_module].preferences
    prefs.cache_dir = str(tmp_path / "cache")
    try:
        settings = bpy.context.scene.d3human
        settings.result_dir, settings.texture_size = str(result_dir), "0"
        assert bpy.ops.d3human.build_scene(detail='MESH_CACHE') == {'FINISHED'}
    finally:
        prefs.cache_dir = ""
    (collection,) = reconstructions()
    body = next(o for o in collection.objects if o.get("d3human_role") == "body")
    path = body.modifiers[0].filepath
    assert path.startswith(str(tmp_path / "cache" / "unsaved_builds")) and os.path.isfile(path)


def test_build_blend_writes_caches_beside_the_blend_with_relative_paths(result_dir,
                                                                         tmp_path):
    out = tmp_path / "shot" / "scene.blend"
    before = snapshot(result_dir)
    with read_only(result_dir):
        assert cli.main(["build-blend", str(result_dir), "--out", str(out),
                         "--texture-size", "32", "--detail", "mesh-cache"]) == 0
    assert snapshot(result_dir) == before
    cache = out.parent / "scene_d3human" / "reconstruction"
    assert (cache / "reconstruction_body.pc2").is_file()
    bpy.ops.wm.open_mainfile(filepath=str(out), load_ui=False)
    body = bpy.data.objects["reconstruction_body"]
    assert body.modifiers[0].filepath == "//scene_d3human/reconstruction/reconstruction_body.pc2"
    paths = [i.filepath for i in bpy.data.images if i.source == 'FILE']
    assert sorted(paths) == ["//scene_d3human/reconstruction/reconstruction_body_albedo.png",
                             "//scene_d3human/reconstruction/reconstruction_cloth_albedo.png"]
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)


def test_the_job_module_never_imports_bpy():
    """It runs in a worker thread, where bpy must not be called."""
    tree = ast.parse(Path(build_job.__file__).read_text())
    names = {alias.name for node in ast.walk(tree) if isinstance(node, ast.Import)
             for alias in node.names}
    names |= {node.module or "" for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
    assert not {n for n in names if n.split(".")[0] == "bpy" or n.startswith("scene")}, names
    assert all(not (isinstance(node, ast.ImportFrom) and node.level == 1)
               for node in ast.walk(tree)), "imports of scene modules (they use bpy)"
