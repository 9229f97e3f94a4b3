"""The batch summary: one row per sequence, as `RESULTS_DIR/summary.csv` and a printed table.

    sequence,status,wall_s,device,error,cd_all_mm

status is `done` (ran in this batch), `failed` (the error column says why) or `skipped`
(already finished by an earlier run). wall_s is the time this run spent on the sequence,
retries included (0 for a skipped one); device and cd_all_mm (Chamfer distance of cloth and
body together, mm, only when the sequence has ground truth) of a skipped sequence come from
the run that finished it.
"""

from __future__ import annotations

import csv
import io
import os
from dataclasses import dataclass

from ..io.atomic import write_bytes

HEADER = ("sequence", "status", "wall_s", "device", "error", "cd_all_mm")
STATUSES = ("done", "failed", "skipped")


@dataclass(frozen=True)
class Row:
    """One sequence's outcome. wall_s: seconds. cd_all_mm: millimetres or None."""

    sequence: str
    status: str
    wall_s: float = 0.0
    device: str = ""
    error: str = ""
    cd_all_mm: float | None = None

    def cells(self) -> list[str]:
        """The CSV cells, in HEADER order."""
        cd = "" if self.cd_all_mm is None else f"{self.cd_all_mm:.2f}"
        return [self.sequence, self.status, f"{self.wall_s:.1f}", self.device,
                one_line(self.error), cd]


def one_line(text: str) -> str:
    """A multi-line message folded onto one line: its non-empty lines joined by '; ', or by
    a space after a line that ends with ':' (a heading of the lines that follow)."""
    out = ""
    for part in (p.strip() for p in text.splitlines()):
        if part:
            out += ("" if not out else " " if out.endswith(":") else "; ") + part
    return out


def to_csv(rows: list[Row]) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(HEADER)
    for row in rows:
        writer.writerow(row.cells())
    return buffer.getvalue()


def write_summary(path: str | os.PathLike, rows: list[Row]) -> None:
    """Write `rows` as CSV to `path`; a reader sees the old file or the new one, never half."""
    write_bytes(path, to_csv(rows).encode("utf-8"))


def read_summary(path: str | os.PathLike) -> list[dict[str, str]]:
    """The rows of a summary.csv as dicts keyed by HEADER (for tests and scripts)."""
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def format_table(rows: list[Row], error_width: int = 80) -> str:
    """A fixed-width text table of `rows`, long error messages cut at `error_width`."""
    table = [list(HEADER)]
    for row in rows:
        cells = row.cells()
        error = cells[4]
        if len(error) > error_width:
            cells[4] = error[:error_width - 3] + "..."
        table.append(cells)
    widths = [max(len(line[i]) for line in table) for i in range(len(HEADER))]
    numeric = {2, 5}
    out = []
    for line in table:
        out.append("  ".join(cell.rjust(w) if i in numeric else cell.ljust(w)
                             for i, (cell, w) in enumerate(zip(line, widths))).rstrip())
    return "\n".join(out)


def counts(rows: list[Row]) -> dict[str, int]:
    """{"done": n, "failed": n, "skipped": n}."""
    return {status: sum(row.status == status for row in rows) for status in STATUSES}
