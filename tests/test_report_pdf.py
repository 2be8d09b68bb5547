"""The report's output speed-ups keep the output: the PDF writer embeds suitable PNGs without re-encoding them
and every image still shows its pixels; the figure workers draw every figure once.

Reference: the pixels Pillow decodes from each PNG file, against the pixels of the
image in the written PDF as pypdf decodes them (a reader independent of the writer).
"""
from __future__ import annotations

import io
import zlib

import numpy as np
import pytest
from PIL import Image

from servo_design.report.pdf import png_idat, write_pdf

pypdf = pytest.importorskip("pypdf")
pytest.importorskip("weasyprint")


def _png(img: Image.Image, **kw) -> bytes:
    buf = io.BytesIO()
    img.save(buf, format="PNG", **kw)
    return buf.getvalue()


def _picture(mode: str) -> Image.Image:
    y, x = np.mgrid[0:40, 0:64]
    rgb = np.stack([(x * 4) % 256, (y * 6) % 256, ((x + y) * 3) % 256], axis=-1).astype(np.uint8)
    img = Image.fromarray(rgb, "RGB")
    return img.convert(mode) if mode != "RGB" else img


def test_png_idat_only_for_plain_8bit_rgb_and_grey():
    rgb = _png(_picture("RGB"), compress_level=1)
    idat = png_idat(rgb)
    assert idat is not None
    # the IDAT data is the zlib stream of the filtered rows: one filter byte + 3 bytes a pixel, a row
    assert len(zlib.decompress(idat)) == 40 * (1 + 64 * 3)
    assert png_idat(_png(_picture("L"))) is not None
    assert png_idat(_png(_picture("RGBA"))) is None                 # alpha: WeasyPrint's own path (SMask)
    assert png_idat(_png(_picture("P"))) is None                    # palette
    assert png_idat(_png(_picture("RGB"), transparency=(0, 0, 0))) is None
    assert png_idat(_png(Image.new("I;16", (8, 8), 300))) is None   # 16 bit
    assert png_idat(b"GIF89a....") is None


def test_pdf_images_keep_their_pixels_and_rgb_data_passes_through(tmp_path):
    pngs = {"rgb": _png(_picture("RGB"), compress_level=1), "grey": _png(_picture("L")),
            "rgba": _png(_picture("RGBA")), "pal": _png(_picture("P"))}
    for name, data in pngs.items():
        (tmp_path / f"{name}.png").write_bytes(data)
    html = "".join(f'<p><img src="{n}.png" style="width: 64px"></p>' for n in pngs)
    write_pdf(html, str(tmp_path), str(tmp_path / "x.pdf"))
    reader = pypdf.PdfReader(str(tmp_path / "x.pdf"))
    xobjects = reader.pages[0]["/Resources"]["/XObject"]
    streams = [xobjects[k].get_object() for k in xobjects]
    images = [s for s in streams if s.get("/Subtype") == "/Image"]
    decoded = {}
    for s in images:
        img = s.decode_as_image()
        decoded.setdefault((img.width, img.height), []).append((s, np.asarray(img.convert("RGB"))))
    want = {n: np.asarray(Image.open(io.BytesIO(d)).convert("RGB")) for n, d in pngs.items()}
    for name, px in want.items():
        assert any(np.array_equal(px, got) for _, got in decoded[(64, 40)]), name
    raw = [s._data for s in images]                                   # the stream as stored in the file
    assert png_idat(pngs["rgb"]) in raw                               # the RGB PNG's IDAT, unchanged
    assert png_idat(pngs["grey"]) in raw


def test_worker_tasks_keep_each_figure_function_in_one_task():
    """Every figure is drawn exactly once; the figures of one function share a task; largest first."""
    from servo_design.report.plots import worker_tasks

    def f():
        pass

    def g():
        pass

    def h():
        pass
    jobs = [(f"j{i}", "s", "t", "c", None, fn, ()) for i, fn in enumerate([h, f, g, f, g, f, g, f])]
    tasks = worker_tasks(jobs)
    assert sorted(i for t in tasks for i in t) == list(range(len(jobs)))
    assert tasks == [[1, 3, 5, 7], [2, 4, 6], [0]]
