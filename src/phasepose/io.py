"""The one image reader and writer of phasepose.

Reads 8- and 16-bit grayscale PNG, TIFF (and, through Pillow, JPEG and other
formats it knows); colour is converted to gray with the ITU-R 601 luma
weights.  Writes 8- or 16-bit PNG and TIFF, atomically.

Sequences of frames, multi-page TIFF stacks and videos (the latter with the
optional ``video`` extra, PyAV), are read one frame at a time by
:func:`open_sequence`, with their frame indices and timestamps.
"""

from __future__ import annotations

import contextlib
import io
import logging
from pathlib import Path

import numpy as np

from .target import atomic_write

__all__ = ["read_image", "write_image", "ImageReadError", "FrameSequence", "open_sequence",
           "IMAGE_SUFFIXES", "VIDEO_SUFFIXES"]

_TIFF = {".tif", ".tiff"}
#: File name suffixes read as single images (a TIFF may hold a stack).
IMAGE_SUFFIXES = frozenset({".png", ".tif", ".tiff", ".jpg", ".jpeg", ".bmp", ".gif", ".webp"})
#: File name suffixes read as videos (optional ``video`` extra).
VIDEO_SUFFIXES = frozenset({".mp4", ".m4v", ".mov", ".avi", ".mkv", ".webm", ".mpg", ".mpeg",
                            ".wmv", ".flv", ".mxf", ".ts"})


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


# -- sequences of frames: multi-page TIFF stacks and videos ----------------------
@contextlib.contextmanager
def _quiet_tifffile():
    """Keep tifffile's warnings about damaged files off the terminal: the
    damage is reported per frame instead."""
    log = logging.getLogger("tifffile")
    level = log.level
    log.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        log.setLevel(level)


class FrameSequence:
    """The frames of one multi-page TIFF stack or video, read in order.

    Open one with :func:`open_sequence`; use it as a context manager.

    Attributes
    ----------
    path : Path
        The file.
    n_frames : int or None
        Number of frames (None for a video whose container does not say).
    shape : tuple of int
        ``(H, W)`` of the first frame: the stack's nominal frame size.
    """

    path: Path
    n_frames: int | None
    shape: tuple[int, int]

    def frames(self, start: int = 0):
        """Iterate ``(index, time, image)`` from frame ``start`` on.

        ``time`` is in seconds from the first frame, or None when the file
        does not give it; ``image`` is a 2-D array, or an
        :class:`ImageReadError` saying why that frame could not be read
        (the iteration goes on with the next frame when it can).
        """
        raise NotImplementedError

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class _TiffSequence(FrameSequence):
    def __init__(self, path: Path):
        import tifffile

        self.path = path
        try:
            with _quiet_tifffile():
                self._tif = tifffile.TiffFile(path)
                self.n_frames = len(self._tif.pages)
                first = self._tif.pages[0]
        except Exception as exc:  # tifffile raises many types for bad files
            raise ImageReadError(f"{path}: not a readable TIFF image ({exc})") from None
        if self.n_frames == 0:
            self.close()
            raise ImageReadError(f"{path}: the TIFF file holds no image")
        self.shape = tuple(first.shape[:2])
        meta = self._tif.imagej_metadata or {}
        self._contiguous = None
        images = meta.get("images")
        if isinstance(images, int) and images > self.n_frames and first.is_contiguous \
                and first.compression == 1 and first.samplesperpixel == 1:
            # An ImageJ stack is written as one block of pixels, its IFDs after it:
            # cut short, the file keeps its first frames even if not their IFDs.
            dtype = first.dtype.newbyteorder(self._tif.byteorder)
            self._contiguous = (first.dataoffsets[0], first.nbytes, dtype, first.shape)
            self.n_frames = images
        interval = meta.get("finterval")
        # ImageJ stores the frame interval of a time-lapse; other TIFFs say nothing.
        self._interval = float(interval) if isinstance(interval, (int, float)) and interval > 0 \
            else None

    def frames(self, start=0):
        for i in range(start, self.n_frames):
            t = None if self._interval is None else i * self._interval
            try:
                with _quiet_tifffile():
                    if self._contiguous is not None:
                        arr = self._read_contiguous(i)
                    else:
                        arr = self._tif.pages[i].asarray()
                yield i, t, _to_gray(np.asarray(arr), f"{self.path} frame {i}")
            except ImageReadError as exc:
                yield i, t, exc
            except Exception as exc:  # truncated data, bad compression, ...
                yield i, t, ImageReadError(f"{self.path} frame {i}: truncated or corrupt "
                                           f"({exc})")

    def _read_contiguous(self, i):
        offset, nbytes, dtype, shape = self._contiguous
        fh = self._tif.filehandle
        fh.seek(offset + i * nbytes)
        data = fh.read(nbytes)
        if len(data) < nbytes:
            raise ImageReadError(f"{self.path} frame {i}: truncated (the file ends "
                                 f"{nbytes - len(data)} bytes early)")
        return np.frombuffer(data, dtype).reshape(shape)

    def close(self):
        tif = getattr(self, "_tif", None)
        if tif is not None:
            tif.close()


class _VideoSequence(FrameSequence):
    def __init__(self, path: Path):
        try:
            import av
        except ImportError:
            raise ImageReadError(f"{path}: reading videos needs the optional 'video' extra "
                                 "(pip install 'phasepose[video]')") from None
        self.path = path
        self._av = av
        try:
            self._container = av.open(str(path))
            stream = self._container.streams.video[0]
        except (IndexError, av.FFmpegError, OSError) as exc:
            raise ImageReadError(f"{path}: not a readable video ({exc})") from None
        self.n_frames = int(stream.frames) or None
        ctx = stream.codec_context
        self.shape = (int(ctx.height), int(ctx.width))
        fmt = ctx.format.name if ctx.format is not None else ""
        # Keep the camera's depth: 9 to 16-bit formats are read as 16-bit gray.
        deep = any(tag in fmt for tag in ("9", "10", "12", "14", "16"))
        self._gray = "gray16le" if deep else "gray"
        rate = stream.average_rate
        self._interval = 1.0 / float(rate) if rate else None

    def frames(self, start=0):
        av = self._av
        index = 0
        stream = self._container.streams.video[0]
        try:
            for frame in self._container.decode(stream):
                if index >= start:
                    t = frame.time
                    if t is None and self._interval is not None:
                        t = index * self._interval
                    yield index, (None if t is None else float(t)), \
                        frame.to_ndarray(format=self._gray)
                index += 1
        except av.FFmpegError as exc:
            yield index, None, ImageReadError(f"{self.path} frame {index} and after: the "
                                              f"video cannot be decoded further ({exc})")

    def close(self):
        container = getattr(self, "_container", None)
        if container is not None:
            container.close()


def open_sequence(path) -> FrameSequence:
    """Open a multi-page TIFF stack or a video to read its frames in order.

    A single-page TIFF is a sequence of one frame.  Videos need the optional
    ``video`` extra (PyAV); frames are converted to gray (8-bit, or 16-bit
    for deeper formats).

    Raises
    ------
    ImageReadError
        If the file is missing or not a readable TIFF or video.
    """
    path = Path(path)
    if not path.is_file():
        raise ImageReadError(f"{path}: cannot be read (no such file)" if not path.exists()
                             else f"{path}: is a folder, not an image file")
    if path.suffix.lower() in VIDEO_SUFFIXES:
        return _VideoSequence(path)
    return _TiffSequence(path)
