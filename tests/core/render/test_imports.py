"""core.render never imports bpy (and works without nvdiffrast)."""
from __future__ import annotations

import subprocess
import sys


def test_render_modules_do_not_import_bpy():
    code = ("import sys, pkgutil, importlib, d3human_addon.core.render as r\n"
            "for m in pkgutil.iter_modules(r.__path__): importlib.import_module(r.__name__ + '.' + m.name)\n"
            "assert 'bpy' not in sys.modules\n")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
