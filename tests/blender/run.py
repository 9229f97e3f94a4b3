"""Run the Blender test suite inside Blender and exit with pytest's status.

    blender -b --factory-startup --python tests/blender/run.py -- [pytest args]
    python tests/blender/run.py [pytest args]        (with the `bpy` module, as in CI)

Blender's user folders are pointed at a fresh temporary folder so the suite installs the
add-on the way a user would without touching the real user preferences.
"""

import os
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))


def _pytest_args(inside_blender: bool) -> list[str]:
    if "--" in sys.argv:
        return sys.argv[sys.argv.index("--") + 1:]
    return [] if inside_blender else sys.argv[1:]


def _import_pytest():
    try:
        import pytest
    except ImportError:
        # Blender's bundled Python has no pytest: borrow the project's virtual environment
        # (Blender 4.2-5.0 bundle Python 3.11, the version the venv is made with).
        version = f"python{sys.version_info.major}.{sys.version_info.minor}"
        sys.path.append(os.path.join(ROOT, ".venv", "lib", version, "site-packages"))
        import pytest
    return pytest


def main() -> int:
    inside_blender = "bpy" in sys.modules  # the Blender binary imported it for us
    args = _pytest_args(inside_blender)
    if not inside_blender:  # the bpy module: must be set before its first import
        os.environ.setdefault("BLENDER_USER_RESOURCES",
                              tempfile.mkdtemp(prefix="d3human-blender-"))
        import bpy  # noqa: F401
    sys.path.insert(0, ROOT)
    pytest = _import_pytest()
    return int(pytest.main([HERE, "-p", "no:cacheprovider", *args]))


if __name__ == "__main__":
    sys.exit(main())
