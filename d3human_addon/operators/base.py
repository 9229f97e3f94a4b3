"""The one way operators turn failures into messages the user can act on."""

import logging
import os
import tempfile
import traceback

import bpy

LOG_PATH = os.path.join(tempfile.gettempdir(), "d3human.log")
_log = logging.getLogger("d3human")


def _log_traceback() -> None:
    with open(LOG_PATH, "a", encoding="utf-8") as fh:
        fh.write(traceback.format_exc() + "\n")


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
            _log_traceback()
            self.report({'ERROR'}, f"{exc} (details in {LOG_PATH})")
            if self.reraise:
                raise
            return {'CANCELLED'}
