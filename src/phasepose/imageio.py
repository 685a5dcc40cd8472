"""The one image reader and writer of phasepose.

Reads 8- and 16-bit grayscale PNG, TIFF (and, through Pillow, JPEG and other
formats it knows); colour is converted to gray with the ITU-R 601 luma
weights.  Writes 8- or 16-bit PNG and TIFF, atomically.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from .target import atomic_write

__all__ = ["read_image", "write_image", "ImageReadError"]

_TIFF = {".tif", ".tiff"}


class ImageReadError(ValueError):
    """An image file could not be read; the message names the file and why."""


def _to_gray(arr: np.ndarray, path) -> np.ndarray:
    if arr.ndim == 2:
        return arr
    if arr.ndim == 3 and arr.shape[-1] in (3, 4):
        rgb = arr[..., :3].astype(np.float64)
        gray = rgb @ np.array([0.299, 0.587, 0.114])
        if np.issubdtype(arr.dtype, np.integer):
            gray = np.rint(gray).astype(arr.dtype)
        return gray
    if arr.ndim == 3 and arr.shape[-1] == 2:  # gray + alpha
        return arr[..., 0]
    raise ImageReadError(f"{path}: not a single 2-D image (array of shape {arr.shape})")


def read_image(path) -> np.ndarray:
    """Read one grayscale image as a 2-D array (its own integer or float dtype).

    Raises
    ------
    ImageReadError
        If the file is missing, empty, truncated or not an image.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except IsADirectoryError:
        raise ImageReadError(f"{path}: is a folder, not an image file") from None
    except OSError as exc:
        raise ImageReadError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if not data:
        raise ImageReadError(f"{path}: the file is empty")
    if path.suffix.lower() in _TIFF or data[:4] in (b"II*\x00", b"MM\x00*"):
        import tifffile

        try:
            with tifffile.TiffFile(io.BytesIO(data)) as tif:
                arr = tif.pages[0].asarray()
        except Exception as exc:  # tifffile raises many types for bad files
            raise ImageReadError(f"{path}: not a readable TIFF image ({exc})") from None
    else:
        from PIL import Image, UnidentifiedImageError

        try:
            with Image.open(io.BytesIO(data)) as im:
                im.load()
                if im.mode in ("I;16", "I;16B", "I;16L", "I"):
                    arr = np.asarray(im).astype(np.uint16 if im.mode != "I" else np.int32)
                elif im.mode in ("L", "F"):
                    arr = np.asarray(im)
                elif im.mode == "1":
                    arr = np.asarray(im.convert("L"))
                else:
                    arr = np.asarray(im.convert("RGB"))
        except UnidentifiedImageError:
            raise ImageReadError(f"{path}: not an image file Pillow can read") from None
        except (OSError, ValueError, SyntaxError) as exc:
            raise ImageReadError(f"{path}: truncated or corrupt image ({exc})") from None
    arr = _to_gray(np.asarray(arr), path)
    if arr.size == 0:
        raise ImageReadError(f"{path}: the image has no pixels")
    return arr


def write_image(path, image: np.ndarray, *, bit_depth: int | None = None) -> None:
    """Write a 2-D integer image to PNG or TIFF, atomically.

    Parameters
    ----------
    path : path-like
        ``.png``, ``.tif`` or ``.tiff``.
    image : ndarray (H, W)
        uint8 or uint16 grey levels (a float image in [0, 1] is scaled to the
        full range of ``bit_depth``).
    bit_depth : int, optional
        8 or 16 (the container depth); default from the dtype.
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in (".png", ".tif", ".tiff"):
        raise ValueError(f"cannot write an image as {ext or 'a file without extension'}: "
                         "use .png, .tif or .tiff")
    arr = np.asarray(image)
    if arr.ndim != 2 or arr.size == 0:
        raise ValueError(f"an image to write must be a non-empty 2-D array, got shape {arr.shape}")
    if np.issubdtype(arr.dtype, np.floating):
        depth = bit_depth or 16
        top = 2**depth - 1
        arr = np.rint(np.clip(arr, 0.0, 1.0) * top).astype(np.uint8 if depth == 8 else np.uint16)
    elif bit_depth == 8 or (bit_depth is None and arr.dtype == np.uint8):
        if arr.max(initial=0) > 255 or arr.min(initial=0) < 0:
            raise ValueError("grey levels do not fit in 8 bits")
        arr = arr.astype(np.uint8)
    else:
        if arr.max(initial=0) > 65535 or arr.min(initial=0) < 0:
            raise ValueError("grey levels do not fit in 16 bits")
        arr = arr.astype(np.uint16)
    if not path.parent.is_dir():
        raise ValueError(f"cannot write {path}: folder {path.parent} does not exist")
    buf = io.BytesIO()
    if ext == ".png":
        from PIL import Image

        Image.fromarray(arr).save(buf, format="PNG")
    else:
        import tifffile

        tifffile.imwrite(buf, arr)
    try:
        atomic_write(path, buf.getvalue())
    except OSError as exc:
        raise ValueError(f"cannot write {path}: {exc.strerror or exc}") from None
