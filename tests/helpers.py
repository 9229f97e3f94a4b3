"""Helpers shared by the plain pytest suite."""

import os
import subprocess
import sys
import textwrap

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# Prepended to a child script: makes the named top-level modules unimportable.
BLOCK_MODULES = textwrap.dedent("""
    import importlib.abc, sys
    class _Block(importlib.abc.MetaPathFinder):
        def __init__(self, names): self.names = set(names)
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in self.names:
                raise ImportError(f"{name} is blocked for this test")
            return None
    sys.meta_path.insert(0, _Block(BLOCKED))
""")


def run_python(code: str, blocked: tuple[str, ...] = (), env: dict | None = None,
               timeout: float = 300) -> subprocess.CompletedProcess:
    """Run `code` in a fresh interpreter from the repository root."""
    prefix = f"BLOCKED = {list(blocked)!r}\n" + BLOCK_MODULES if blocked else ""
    full_env = {**os.environ, **(env or {})}
    return subprocess.run([sys.executable, "-c", prefix + textwrap.dedent(code)],
                          cwd=ROOT, capture_output=True, text=True, timeout=timeout,
                          env=full_env)
