"""The real format and pixel size of an image file, read from its header before decoding.

OpenCV picks a decoder by the file's first bytes, not by its name, so a `.png` may hold a
JPEG, TIFF or WebP whose header asks for gigabytes. `image_header` reads the header of every
format we decode (PNG, JPEG, TIFF/BigTIFF, WebP, BMP, GIF) and refuses anything else, so
that a size limit can be applied before any decoder allocates memory.
"""

from __future__ import annotations

import re
from typing import NamedTuple

ACCEPTED = "PNG, JPEG, TIFF, WebP, BMP or GIF"

# Formats OpenCV would also decode, named so that the refusal says what the file is.
_KNOWN_REFUSED = ((b"\x76\x2f\x31\x01", "OpenEXR"), (b"#?RADIANCE", "Radiance HDR"),
                  (b"#?RGBE", "Radiance HDR"), (b"\x00\x00\x00\x0cjP  ", "JPEG 2000"),
                  (b"\xffO\xffQ", "JPEG 2000"), (b"\x59\xa6\x6a\x95", "Sun raster"),
                  (b"PF", "PFM"), (b"Pf", "PFM"))

# JPEG start-of-frame markers (baseline, extended, progressive, lossless; Huffman or
# arithmetic); 0xC4 (DHT), 0xC8 (reserved) and 0xCC (DAC) are not frames.
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
_JPEG_STANDALONE = frozenset(range(0xD0, 0xD8)) | {0x01}  # RSTn, TEM: no length field
_JPEG_FILL = re.compile(rb"\xff+")
# Real files carry tens of JPEG segments before the frame and tens of TIFF tags; a crafted
# one with millions would keep the header walk busy for minutes.
MAX_SEGMENTS = 4096

# TIFF tags read: ImageWidth, ImageLength, SamplesPerPixel, TileWidth, TileLength.
_TIFF_TAGS = {256: "width", 257: "height", 277: "samples", 322: "tile_width",
              323: "tile_height"}
_TIFF_MAX_SAMPLES = 4


class HeaderError(ValueError):
    """The header is not one of the accepted formats, or is malformed."""


def _uint(data: bytes, offset: int, size: int, order: str) -> int:
    if offset < 0 or offset + size > len(data):
        raise HeaderError("truncated header")
    return int.from_bytes(data[offset:offset + size], order)


def _png(data: bytes) -> tuple[int, int]:
    if data[12:16] != b"IHDR":
        raise HeaderError("PNG without an IHDR header chunk")
    return _uint(data, 16, 4, "big"), _uint(data, 20, 4, "big")


def _jpeg(data: bytes) -> tuple[int, int]:
    # Walk the marker segments up to the first frame header, as the decoder does; anything
    # it would have to guess around (stray bytes, scan data before a frame) is refused.
    pos = 2
    for _ in range(MAX_SEGMENTS):
        fill = _JPEG_FILL.match(data, pos)
        if fill is None:
            raise HeaderError(f"JPEG marker expected at byte {pos}")
        pos = fill.end()
        marker = _uint(data, pos, 1, "big")
        pos += 1
        if marker in _JPEG_STANDALONE:
            continue
        if marker in (0x00, 0xD8, 0xD9, 0xDA):
            raise HeaderError("JPEG without a frame header before its image data")
        length = _uint(data, pos, 2, "big")
        if length < 2:
            raise HeaderError(f"JPEG segment at byte {pos} has length {length}")
        if marker in _JPEG_SOF:
            height, width = _uint(data, pos + 3, 2, "big"), _uint(data, pos + 5, 2, "big")
            if height == 0:
                raise HeaderError("JPEG whose height is given after the image data (DNL)")
            return width, height
        pos += length
    raise HeaderError(f"JPEG with more than {MAX_SEGMENTS} segments before its frame header")


def _tiff(data: bytes) -> tuple[int, int, int]:
    order = "little" if data[:2] == b"II" else "big"
    big = _uint(data, 2, 2, order) == 43
    if big:
        if _uint(data, 4, 2, order) != 8:
            raise HeaderError("BigTIFF with an offset size other than 8")
        ifd, count_size, entry_size = _uint(data, 8, 8, order), 8, 20
    else:
        ifd, count_size, entry_size = _uint(data, 4, 4, order), 2, 12
    values_size = 8 if big else 4
    # Types: SHORT (3), LONG (4), LONG8 (16, BigTIFF); anything else is not a size.
    sizes = {3: 2, 4: 4, 16: 8}
    count = _uint(data, ifd, count_size, order)
    if count > MAX_SEGMENTS:
        raise HeaderError(f"TIFF directory with {count} entries")
    found: dict[str, int] = {}
    for k in range(count):
        entry = ifd + count_size + k * entry_size
        name = _TIFF_TAGS.get(_uint(data, entry, 2, order))
        if name is None:
            continue
        kind = _uint(data, entry + 2, 2, order)
        if kind not in sizes or _uint(data, entry + 4, values_size, order) != 1:
            raise HeaderError(f"TIFF {name} tag is not a single integer")
        found[name] = _uint(data, entry + 4 + values_size, sizes[kind], order)
    if "width" not in found or "height" not in found:
        raise HeaderError("TIFF without ImageWidth and ImageLength")
    if found.get("samples", 1) > _TIFF_MAX_SAMPLES:
        raise HeaderError(f"TIFF with {found['samples']} samples per pixel "
                          f"(at most {_TIFF_MAX_SAMPLES} are read)")
    # The decoder allocates a whole tile, whatever the image size.
    tile = found.get("tile_width", 0) * found.get("tile_height", 0)
    return found["width"], found["height"], tile


def _webp(data: bytes) -> tuple[int, int]:
    chunk = data[12:16]
    if chunk == b"VP8 ":
        if data[23:26] != b"\x9d\x01\x2a":
            raise HeaderError("WebP (lossy) without a frame start code")
        return _uint(data, 26, 2, "little") & 0x3FFF, _uint(data, 28, 2, "little") & 0x3FFF
    if chunk == b"VP8L":
        if _uint(data, 20, 1, "little") != 0x2F:
            raise HeaderError("WebP (lossless) without its signature byte")
        bits = _uint(data, 21, 4, "little")
        return (bits & 0x3FFF) + 1, ((bits >> 14) & 0x3FFF) + 1
    if chunk == b"VP8X":  # extended: the canvas size
        return _uint(data, 24, 3, "little") + 1, _uint(data, 27, 3, "little") + 1
    raise HeaderError(f"WebP with an unknown first chunk {chunk!r}")


def _bmp(data: bytes) -> tuple[int, int]:
    header = _uint(data, 14, 4, "little")
    if header == 12:  # OS/2 BITMAPCOREHEADER: 16-bit sizes
        return _uint(data, 18, 2, "little"), _uint(data, 20, 2, "little")
    if header < 16 or len(data) < 26:
        raise HeaderError(f"BMP with an unknown header size {header}")
    width = int.from_bytes(data[18:22], "little", signed=True)
    height = int.from_bytes(data[22:26], "little", signed=True)
    return width, abs(height)  # a negative height means rows stored top-down


def _gif(data: bytes) -> tuple[int, int]:
    return _uint(data, 6, 2, "little"), _uint(data, 8, 2, "little")


def _known_name(data: bytes) -> str | None:
    for magic, name in _KNOWN_REFUSED:
        if data.startswith(magic):
            return name
    if data[:1] == b"P" and data[1:2] in (b"1", b"2", b"3", b"4", b"5", b"6", b"7") \
            and data[2:3].isspace():
        return "PNM"
    return None


class ImageHeader(NamedTuple):
    """What an image header declares. `buffer_pixels`: the largest pixel buffer the decoder
    allocates at once (width * height, or a TIFF tile when that is larger)."""

    format: str
    width: int
    height: int
    buffer_pixels: int


def image_header(data: bytes) -> ImageHeader:
    """The format and size an image file's header declares, without decoding it.

    Args:
        data: the file's bytes (the whole file: a JPEG's frame header may come late).
    Raises:
        HeaderError: not one of the accepted formats, or a header that does not parse.
    """
    if not isinstance(data, bytes):
        data = bytes(data)
    if not data:
        raise HeaderError("empty file")
    tile = 0
    if data.startswith(b"\x89PNG\r\n\x1a\n"):
        name, (width, height) = "PNG", _png(data)
    elif data.startswith(b"\xff\xd8\xff"):
        name, (width, height) = "JPEG", _jpeg(data)
    elif data[:4] in (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+"):
        name, (width, height, tile) = "TIFF", _tiff(data)
    elif data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        name, (width, height) = "WebP", _webp(data)
    elif data.startswith(b"BM"):
        name, (width, height) = "BMP", _bmp(data)
    elif data[:6] in (b"GIF87a", b"GIF89a"):
        name, (width, height) = "GIF", _gif(data)
    else:
        known = _known_name(data)
        if known:
            raise HeaderError(f"holds {known} data; only {ACCEPTED} images are read")
        raise HeaderError(f"not a {ACCEPTED} image (unknown file signature)")
    if width <= 0 or height <= 0:
        raise HeaderError(f"{name} header declares an empty {width}x{height} image")
    return ImageHeader(name, width, height, max(width * height, tile))
