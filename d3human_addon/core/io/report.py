"""The validation report: every problem found in a sequence folder, with its file."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ..errors import InputError

ERROR = "error"
WARNING = "warning"


def printable(text: object, keep_newlines: bool = False) -> str:
    """`text` safe to print on any terminal and to store in a UTF-8 string.

    File names are bytes on POSIX: one that is not UTF-8 reaches Python with surrogate
    escapes, which a strict UTF-8 stream (or Blender's string properties) cannot encode,
    and one holding control characters would drive the terminal. Undecodable bytes are
    shown as \\xNN and non-printable characters (controls, bidi overrides) as \\xNN,
    \\uNNNN. `keep_newlines` keeps the lines of a multi-line message (a file name with a
    newline then splits its line, but cannot reach the terminal's control sequences).
    """
    text = str(text)
    if text.isprintable():
        return text
    out = []
    for char in text:
        code = ord(char)
        if char.isprintable() or (keep_newlines and char == "\n"):
            out.append(char)
        elif 0xDC80 <= code <= 0xDCFF:  # an undecodable byte (surrogateescape)
            out.append(f"\\x{code - 0xDC00:02x}")
        elif code < 0x100:
            out.append(f"\\x{code:02x}")
        elif code < 0x10000:
            out.append(f"\\u{code:04x}")
        else:
            out.append(f"\\U{code:08x}")
    return "".join(out)


@dataclass(frozen=True)
class Problem:
    """One finding. `file` is relative to the sequence folder ("" for the folder itself)."""

    severity: str
    file: str
    message: str

    def __str__(self) -> str:
        return printable(f"{self.severity}: {self.file or '.'}: {self.message}")


@dataclass
class ValidationReport:
    """Everything `validate` found, errors and warnings, in folder order.

    Attributes:
        path: the sequence folder.
        problems: all findings; errors block reconstruction, warnings do not.
        frames, width, height, body_model: what the folder declares (None when unreadable).
        has_normals: whether the optional normals/ folder is present.
    """

    path: Path
    problems: list[Problem] = field(default_factory=list)
    frames: int | None = None
    width: int | None = None
    height: int | None = None
    body_model: str | None = None
    has_normals: bool = False
    size_source: str = "sequence.json says"  # how size messages name their reference

    def error(self, file: str, message: str) -> None:
        self.problems.append(Problem(ERROR, file, message))

    def warning(self, file: str, message: str) -> None:
        self.problems.append(Problem(WARNING, file, message))

    @property
    def errors(self) -> list[Problem]:
        return [p for p in self.problems if p.severity == ERROR]

    @property
    def warnings(self) -> list[Problem]:
        return [p for p in self.problems if p.severity == WARNING]

    @property
    def ok(self) -> bool:
        """True when there is no error (warnings allowed)."""
        return not self.errors

    def to_dict(self) -> dict:
        """JSON-ready form (the `d3human validate --json` output)."""
        return {"path": str(self.path), "ok": self.ok, "frames": self.frames,
                "width": self.width, "height": self.height, "body_model": self.body_model,
                "has_normals": self.has_normals,
                "errors": len(self.errors), "warnings": len(self.warnings),
                "problems": [{"severity": p.severity, "file": p.file, "message": p.message}
                             for p in self.problems]}

    def format_text(self) -> str:
        """Human-readable report: a summary line, then one line per problem (file names
        escaped by `printable`, so the text prints on any terminal)."""
        if self.frames is not None and self.width is not None:
            what = (f"{self.frames} frames, {self.width}x{self.height}, "
                    f"body model {self.body_model or '?'}"
                    f"{', with normals' if self.has_normals else ''}")
        else:
            what = "sequence description unreadable"
        status = "OK" if self.ok else "INVALID"
        lines = [f"{printable(self.path)}: {status} ({what}); "
                 f"{len(self.errors)} error(s), {len(self.warnings)} warning(s)"]
        lines += [f"  {p}" for p in self.problems]
        return "\n".join(lines)

    def raise_for_errors(self) -> None:
        """Raise InputError listing every error, if there is any."""
        if not self.ok:
            listed = "\n".join(f"  {p}" for p in self.errors)
            raise InputError(f"{printable(self.path)} is not a valid sequence folder "
                             f"({len(self.errors)} error(s)):\n{listed}")
