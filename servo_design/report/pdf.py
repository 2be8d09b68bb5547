"""Writing a PDF with WeasyPrint, with the report's PNGs embedded as they are.

WeasyPrint (checked on 70; tests/test_report_pdf.py notices a change) embeds a PNG by decoding it and encoding it
again with Pillow at zlib's default level, only to keep the compressed pixel
data (the IDAT chunks) as the PDF image stream (``/FlateDecode`` with the PNG
predictors). For an 8-bit RGB or grey PNG without interlacing those chunks are
already exactly that stream, so :func:`write_pdf` hands them over unchanged:
on the main job's 42 figures this saves about 1.2 s of the 1.7 s that
``write_pdf`` took. Any other image (alpha, palette, 16 bit, interlaced, not a
PNG, a WeasyPrint without the hook) takes WeasyPrint's own path.
"""
from __future__ import annotations

import contextlib
import io
import struct
from typing import Iterator

_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def png_idat(data: bytes) -> bytes | None:
    """The joined IDAT chunks of PNG ``data`` if they can be a PDF image stream as they are (8-bit RGB or
    grey, no interlacing, no palette); else None."""
    if not data.startswith(_SIGNATURE) or len(data) < 33 or data[12:16] != b"IHDR":
        return None
    bit_depth, color_type, interlace = data[24], data[25], data[28]
    if bit_depth != 8 or color_type not in (0, 2) or interlace != 0:
        return None
    out, pos, n = [], 8, len(data)
    while pos + 8 <= n:
        length, kind = struct.unpack(">I4s", data[pos:pos + 8])
        if kind == b"IDAT":
            out.append(data[pos + 8:pos + 8 + length])
        elif kind == b"tRNS":      # a transparent colour: WeasyPrint makes an alpha mask of it
            return None
        elif kind == b"IEND":
            break
        pos += 12 + length         # length, type, data, CRC
    return b"".join(out) if out else None


@contextlib.contextmanager
def png_passthrough() -> Iterator[None]:
    """While active, WeasyPrint embeds a suitable PNG's compressed data without re-encoding it."""
    try:
        from weasyprint.images import RasterImage
        original = RasterImage.__dict__["_get_png_data"].__func__
    except (ImportError, KeyError, AttributeError):     # another WeasyPrint: its own (slower) path
        yield
        return

    def get_png_data(pillow_image):
        fp = getattr(pillow_image, "fp", None)
        # (WeasyPrint opens the image from its bytes just before; a converted image has no fp)
        if getattr(pillow_image, "format", None) == "PNG" and isinstance(fp, io.BytesIO):
            idat = png_idat(fp.getvalue())
            if idat is not None:
                return idat
        return original(pillow_image)

    RasterImage._get_png_data = staticmethod(get_png_data)
    try:
        yield
    finally:
        RasterImage._get_png_data = staticmethod(original)


def write_pdf(html: str, base_url: str, target) -> None:
    """Render ``html`` (relative links resolved against the folder ``base_url``) to the PDF ``target``."""
    import logging

    import weasyprint
    logging.getLogger("weasyprint").setLevel(logging.ERROR)
    logging.getLogger("fontTools").setLevel(logging.ERROR)
    with png_passthrough():
        weasyprint.HTML(string=html, base_url=base_url).write_pdf(target)
