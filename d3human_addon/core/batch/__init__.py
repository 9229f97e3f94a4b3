"""core.batch: many sequences as Ray tasks (`d3human batch`).

Ray is optional: only `driver.stream`/`driver.connect` need it, and they import it inside
the call, so importing this package works without Ray.
"""

from .driver import BatchSettings, RayMissingError, Update, connect, import_ray, stream
from .manifest import Entry, read_manifest
from .records import is_complete, is_finished, read_record
from .summary import HEADER, Row, format_table, read_summary, write_summary
from .task import TaskOptions, run_sequence

__all__ = ["BatchSettings", "Entry", "HEADER", "RayMissingError", "Row", "TaskOptions",
           "Update", "connect", "format_table", "import_ray", "is_complete", "is_finished",
           "read_manifest", "read_record", "read_summary", "run_sequence", "stream",
           "write_summary"]
