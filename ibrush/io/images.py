"""HDR and LDR image files. Arrays are ``(H, W, 3)`` float32 linear RGB (HDR) or uint8 sRGB (PNG).

EXR goes through the OpenEXR package (float32 RGB, no compression surprises); Radiance ``.hdr``
is read through Mitsuba's ``Bitmap``; PNG through Pillow. All writes are atomic.
"""
from __future__ import annotations

import io
import re
import tempfile
from pathlib import Path

import numpy as np
import OpenEXR
from PIL import Image, UnidentifiedImageError

from ..core.backend import mitsuba
from ..core.cache import atomic_path
from ..core.errors import IbrushError


def write_exr(path, image) -> None:
    """Write ``(H, W, 3)`` float linear RGB as a float32 EXR (atomically)."""
    img = np.ascontiguousarray(np.asarray(image, np.float32))
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise ValueError(f"expected an (H, W, 3) image, got shape {img.shape}")
    channels = {"RGB" if img.shape[2] == 3 else "RGBA": img}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with atomic_path(path, suffix=".exr") as tmp:
        with OpenEXR.File(header, channels) as f:
            f.write(str(tmp))


def _unreadable(suffix: str) -> str:
    kind = suffix[1:].upper() or "HDR"
    return f"not a readable {kind} image (damaged or cut short, or another kind of file named .{kind.lower()})"


_HDR_SIZE = re.compile(rb"^[-+][XY] (\d+) [-+][XY] (\d+)$")


def hdr_image_size(path) -> tuple[int, int]:
    """``(width, height)`` of an EXR or Radiance HDR file from its header alone (nothing decoded:
    what a size limit checks before the work); :class:`IbrushError` for a file that is not one."""
    path = Path(path)
    suffix = path.suffix.lower()
    try:
        if suffix == ".exr":
            with OpenEXR.File(str(path), header_only=True) as f:
                lo, hi = f.header()["dataWindow"]
            return int(hi[0] - lo[0] + 1), int(hi[1] - lo[1] + 1)
        with open(path, "rb") as fh:
            head = fh.read(65536)
        lines = head.split(b"\n")
        if lines and lines[0].startswith(b"#?"):
            for ln in lines[1:]:
                m = _HDR_SIZE.match(ln.strip())
                if m:
                    a, b = int(m.group(1)), int(m.group(2))
                    return (b, a) if ln.strip()[1:2] == b"Y" else (a, b)
    except Exception:
        pass
    raise IbrushError(_unreadable(suffix), file=path)


def read_hdr_image(path) -> np.ndarray:
    """Read an EXR or Radiance HDR file as ``(H, W, 3)`` float32 linear RGB, values as stored.

    Raises :class:`IbrushError` for unreadable files, wrong channel layouts, NaN or infinite texels.
    Negative texels (lossy EXR compression rings around bright lights) are returned as they are: an
    env map's loading rule (:mod:`ibrush.lighting.lossy`) decides whether they are clamped or refused.
    """
    path = Path(path)
    if not path.exists():
        raise IbrushError("image file does not exist", file=path)
    suffix = path.suffix.lower()
    try:
        if suffix == ".exr":
            with OpenEXR.File(str(path)) as f:
                ch = f.channels()
                if "RGB" in ch:
                    img = np.asarray(ch["RGB"].pixels, np.float32)
                elif "RGBA" in ch:
                    img = np.asarray(ch["RGBA"].pixels, np.float32)[..., :3]
                elif all(c in ch for c in "RGB"):
                    img = np.stack([np.asarray(ch[c].pixels, np.float32) for c in "RGB"], -1)
                elif "Y" in ch:
                    y = np.asarray(ch["Y"].pixels, np.float32)
                    img = np.stack([y, y, y], -1)
                else:
                    raise IbrushError(f"EXR has no RGB channels (has {sorted(ch)})", file=path)
        elif suffix in (".hdr", ".pic", ".rgbe"):
            mi = mitsuba()
            bmp = mi.Bitmap(str(path))
            bmp = bmp.convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.Float32, srgb_gamma=False)
            img = np.array(bmp, np.float32)
        else:
            raise IbrushError(f"unsupported HDR image type '{path.suffix}' (use .exr or .hdr)", file=path)
    except IbrushError:
        raise
    except Exception:  # the library's own words name its internals, not what to do
        raise IbrushError(_unreadable(suffix), file=path) from None
    if img.ndim == 2:
        img = np.stack([img] * 3, -1)
    if not np.isfinite(img).all():
        raise IbrushError(f"{int((~np.isfinite(img)).any(-1).sum())} texels are NaN or infinite", file=path)
    return img


def write_png(path, rgb_uint8) -> None:
    """Write ``(H, W, 3|4)`` uint8 as PNG (atomically)."""
    arr = np.ascontiguousarray(rgb_uint8, np.uint8)
    with atomic_path(path, suffix=".png") as tmp:
        Image.fromarray(arr).save(tmp, format="PNG")


def read_ldr_image(path) -> np.ndarray:
    """Read a PNG/JPEG as ``(H, W, 3)`` uint8 sRGB."""
    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("RGB"), np.uint8)
    except FileNotFoundError:
        raise IbrushError("image file does not exist", file=path) from None
    except (UnidentifiedImageError, OSError) as exc:
        raise IbrushError(f"not a readable image ({exc})", file=path) from None


#: pixel budget of an uploaded image (decompression bombs are refused before decoding)
MAX_IMAGE_PIXELS = 40_000_000


def exr_bytes(image) -> bytes:
    """``(H, W, 3)`` linear RGB as the bytes of an EXR file (what :func:`write_exr` writes)."""
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "image.exr"
        write_exr(p, image)
        return p.read_bytes()


def png_bytes(rgb_uint8) -> bytes:
    """``(H, W, 3|4)`` uint8 as the bytes of a PNG file."""
    out = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgb_uint8, np.uint8)).save(out, format="PNG")
    return out.getvalue()


def sanitize_image(data: bytes, max_side: int = 4096, max_pixels: int = MAX_IMAGE_PIXELS) -> bytes:
    """Decode an uploaded PNG/JPEG/WebP (at most ``max_pixels``) and re-encode it as an RGB PNG
    whose longer side is at most ``max_side`` pixels. Anything else is an :class:`IbrushError`
    with ``field="file"``."""
    Image.MAX_IMAGE_PIXELS = max_pixels
    try:
        with Image.open(io.BytesIO(data)) as im:
            if im.format not in ("PNG", "JPEG", "WEBP"):
                raise IbrushError(f"unsupported image type {im.format} (use PNG or JPEG)", field="file")
            if im.width * im.height > max_pixels:
                raise IbrushError(f"image too large ({im.width} x {im.height} pixels; at most {max_pixels:,})",
                                  field="file")
            im = im.convert("RGB")
            if max(im.size) > max_side:
                im.thumbnail((max_side, max_side), Image.LANCZOS)
            out = io.BytesIO()
            im.save(out, format="PNG")
            return out.getvalue()
    except IbrushError:
        raise
    except UnidentifiedImageError:
        raise IbrushError("not a readable image (not a PNG, JPEG or WebP file, or a damaged one)", field="file") from None
    except Image.DecompressionBombError:  # Pillow's own message quotes twice the limit set
        raise IbrushError(f"image too large (over the limit of {max_pixels:,} pixels)", field="file") from None
    except (OSError, ValueError) as exc:
        text = re.sub(r"<_io\.BytesIO object at 0x[0-9a-fA-F]+>", "the upload", str(exc))
        raise IbrushError(f"not a readable image ({text})", field="file") from None
