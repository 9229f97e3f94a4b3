"""The one way operators turn failures into messages the user can act on."""

import logging
import os
import traceback

import bpy

LOG_NAME = "d3human.log"
_log = logging.getLogger("d3human")


def _user_folder() -> str:
    """The add-on's folder among the user's own Blender files (the extension's user folder,
    or under the user scripts folder for a legacy add-on), else the user's cache folder."""
    from ..preferences import addon_package

    try:
        return bpy.utils.extension_path_user(addon_package(), path="", create=True)
    except (ValueError, AttributeError):
        pass
    base = bpy.utils.user_resource('SCRIPTS', path="d3human")
    if base:
        return base
    cache = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(cache, "d3human")


def log_dir() -> str:
    """The folder of the add-on's logs, readable by this user only (0700): never a folder
    shared with other users such as /tmp, where another user could pre-create the file."""
    folder = os.path.join(_user_folder(), "logs")
    os.makedirs(folder, mode=0o700, exist_ok=True)
    os.chmod(folder, 0o700)  # makedirs' mode is masked by the umask, and the folder may exist
    return folder


def log_path() -> str:
    return os.path.join(log_dir(), LOG_NAME)


def _log_traceback() -> str:
    """Append the current traceback to the log; returns where, or "" when it cannot."""
    try:
        path = log_path()
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o600)
        with os.fdopen(fd, "a", encoding="utf-8") as fh:
            fh.write(traceback.format_exc() + "\n")
        return path
    except OSError as exc:
        _log.warning("cannot write the d3human log: %s", exc)
        return ""


class HardenedOperator(bpy.types.Operator):
    """Base class: subclasses implement `run(context)`; errors become a report."""

    # Tests set this to see the real exception instead of a report.
    reraise = bool(os.environ.get("D3HUMAN_RERAISE"))

    def run(self, context):
        raise NotImplementedError

    def execute(self, context):
        try:
            return self.run(context)
        except Exception as exc:  # noqa: BLE001 - every failure must reach the user
            from ..core.io.report import printable

            where = _log_traceback()
            text = printable(str(exc))  # file names may hold undecodable bytes or escapes
            self.report({'ERROR'}, f"{text} (details in {printable(where)})" if where else text)
            if self.reraise:
                raise
            return {'CANCELLED'}
