"""The one image reader and writer of phasepose.

Reads 8- and 16-bit grayscale PNG, TIFF (and, through Pillow, JPEG and other
formats it knows); colour is converted to gray with the ITU-R 601 luma
weights.  Writes 8- or 16-bit PNG and TIFF, atomically.

Sequences of frames, multi-page TIFF stacks and videos (the latter with the
optional ``video`` extra, PyAV), are read one frame at a time by
:func:`open_sequence`, with their frame indices and timestamps.

Every reader refuses, with an :class:`ImageReadError`, what is not a regular
file (a folder, a FIFO, a device such as ``/dev/zero``) before opening it for
reading, and an image whose header claims more than :data:`MAX_PIXELS`
pixels before any pixel is decoded.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import re
import struct
import warnings
from pathlib import Path

import numpy as np

from . import _files
from ._files import atomic_write

__all__ = ["read_image", "write_image", "ImageReadError", "FrameSequence", "open_sequence",
           "IMAGE_SUFFIXES", "VIDEO_SUFFIXES", "MAX_PIXELS", "check_pixels", "open_regular_file"]

_TIFF = {".tif", ".tiff"}
_TIFF_MAGIC = (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+")  # classic and BigTIFF
#: File name suffixes read as single images (a TIFF may hold a stack).
IMAGE_SUFFIXES = frozenset({".png", ".tif", ".tiff", ".jpg", ".jpeg", ".bmp", ".gif", ".webp"})
#: File name suffixes read as videos (optional ``video`` extra).
VIDEO_SUFFIXES = frozenset({".mp4", ".m4v", ".mov", ".avi", ".mkv", ".webm", ".mpg", ".mpeg",
                            ".wmv", ".flv", ".mxf", ".ts"})

#: Largest image (or frame) read, in pixels (width x height), checked from the file's header
#: before any pixel is decoded, so that a forged header cannot make a reader allocate without
#: bound.  Measuring takes about 32 bytes per pixel (a 4096 x 4096 image peaks at 0.53 GB), so
#: 2**27 pixels (134 Mpx, 11585 x 11585) asks about 4 GB; the largest camera sensors are near
#: 150 Mpx.  It is also below Pillow's own refusal (179 Mpx, ``PIL.Image.MAX_IMAGE_PIXELS``
#: times 2), which must be raised with it for larger PNG or JPEG files.  A whole-target picture
#: of ``phasepose generate`` (607 Mpx for 12 bits) is above it: it is not a camera image.
MAX_PIXELS = 2**27


class ImageReadError(ValueError):
    """An image file could not be read; the message names the file and why."""


def open_regular_file(path, what: str = "an image file", *, error=ImageReadError,
                      cannot: str = "{path}: cannot be read ({why})"):
    """:func:`phasepose._files.open_regular_file`, raising :class:`ImageReadError`."""
    return _files.open_regular_file(path, what, error=error, cannot=cannot)


def check_pixels(path, width: int, height: int, max_pixels: int | None = None,
                 what: str = "") -> None:
    """Raise :class:`ImageReadError` if a ``width`` x ``height`` image is above the limit.

    ``max_pixels`` defaults to :data:`MAX_PIXELS` (read at call time).
    """
    limit = MAX_PIXELS if max_pixels is None else max_pixels
    n = int(width) * int(height)
    if n > limit:
        raise ImageReadError(
            f"{path}{what} is {width} x {height} = {n / 1e6:.1f} Mpx, above the limit of "
            f"{limit / 1e6:.1f} Mpx; not read (raise phasepose.io.MAX_PIXELS to read larger "
            "images)")


_RAW_BYTES = re.compile(r"""\s*(\w+=)?b(['"])(?:\\.|(?!\2).)*\2""")


def _reason(exc: BaseException) -> str:
    """A library's error message on one short line, without raw file bytes."""
    text = _RAW_BYTES.sub("", str(exc))
    text = " ".join(text.split()).rstrip(":,; ") or type(exc).__name__
    return text if len(text) <= 160 else text[:157] + "..."


# -- image sizes from the headers, before decoding ----------------------------------
def _header_size(fh) -> tuple[int, int] | None:
    """``(width, height)`` claimed by a PNG, JPEG, GIF or BMP header, else None."""
    fh.seek(0)
    head = fh.read(32)
    if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR" and len(head) >= 24:
        return struct.unpack(">II", head[16:24])
    if head[:6] in (b"GIF87a", b"GIF89a") and len(head) >= 10:
        return struct.unpack("<HH", head[6:10])
    if head[:2] == b"BM" and len(head) >= 26:
        if struct.unpack("<I", head[14:18])[0] == 12:  # OS/2 bitmap header
            return struct.unpack("<HH", head[18:22])
        w, h = struct.unpack("<ii", head[18:26])
        return abs(w), abs(h)
    if head[:2] == b"\xff\xd8":
        return _jpeg_size(fh)
    return None


_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}


def _jpeg_size(fh) -> tuple[int, int] | None:
    """The size in the first start-of-frame segment of a JPEG, walking its segments."""
    fh.seek(2)
    for _ in range(4096):  # segments before the frame header: a real file has a dozen
        byte = fh.read(1)
        if byte != b"\xff":
            return None
        marker = fh.read(1)
        while marker == b"\xff":  # fill bytes
            marker = fh.read(1)
        if not marker:
            return None
        code = marker[0]
        if code == 0x01 or 0xD0 <= code <= 0xD8:  # markers without a length
            continue
        raw = fh.read(2)
        if len(raw) < 2:
            return None
        length = struct.unpack(">H", raw)[0]
        if code in _JPEG_SOF:
            raw = fh.read(5)
            if len(raw) < 5:
                return None
            height, width = struct.unpack(">xHH", raw)
            return width, height
        if length < 2:
            return None
        fh.seek(length - 2, os.SEEK_CUR)
    return None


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


def read_image(path, *, max_pixels: int | None = None) -> np.ndarray:
    """Read one grayscale image as a 2-D array (its own integer or float dtype).

    Parameters
    ----------
    path : path-like
        A regular file: PNG, TIFF (its first page), JPEG or another format
        Pillow reads.
    max_pixels : int, optional
        Largest width x height read; default :data:`MAX_PIXELS`.  It is
        checked from the file's header, before any pixel is decoded.

    Raises
    ------
    ImageReadError
        If the file is missing, empty, not a regular file, truncated, above
        the size limit or not an image: always this type, with a one-line
        message that names the file.
    """
    path = Path(path)
    fh, size = open_regular_file(path)
    with fh:
        if not size:
            raise ImageReadError(f"{path}: the file is empty")
        try:
            head = fh.read(4)
            if path.suffix.lower() in _TIFF or head in _TIFF_MAGIC:
                arr = _read_tiff(fh, size, head, path, max_pixels)
            else:
                arr = _read_pillow(fh, path, max_pixels)
        except ImageReadError:
            raise
        except Exception as exc:  # a reader's bug or an odd file must still be one row
            raise ImageReadError(f"{path}: truncated or corrupt image ({_reason(exc)})") from None
    arr = _to_gray(np.asarray(arr), path)
    if arr.size == 0:
        raise ImageReadError(f"{path}: the image has no pixels")
    return arr


def _read_pillow(fh, path: Path, max_pixels) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    claimed = _header_size(fh)
    if claimed is not None:
        check_pixels(path, *claimed, max_pixels)
    fh.seek(0)
    try:
        with warnings.catch_warnings():
            # Pillow warns above 89 Mpx: the limit here is MAX_PIXELS, checked just below.
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(fh) as im:
                check_pixels(path, *im.size, max_pixels)
                im.load()
                if im.mode in ("I;16", "I;16B", "I;16L", "I"):
                    return np.asarray(im).astype(np.uint16 if im.mode != "I" else np.int32)
                if im.mode in ("L", "F"):
                    return np.asarray(im)
                if im.mode == "1":
                    return np.asarray(im.convert("L"))
                return np.asarray(im.convert("RGB"))
    except UnidentifiedImageError:
        raise ImageReadError(f"{path}: not an image file Pillow can read") from None
    except Image.DecompressionBombError as exc:
        found = re.search(r"\((\d+) pixels\)", str(exc))
        claim = f"{int(found.group(1)) / 1e6:.1f} Mpx" if found else "an image"
        raise ImageReadError(
            f"{path} is {claim}, above the limit of Pillow (PIL.Image.MAX_IMAGE_PIXELS "
            "times 2); not read") from None
    except (OSError, ValueError, SyntaxError, EOFError) as exc:
        if isinstance(exc, ImageReadError):
            raise
        raise ImageReadError(f"{path}: truncated or corrupt image ({_reason(exc)})") from None


def _page_size(page) -> tuple[int, int]:
    width = getattr(page, "imagewidth", None)
    if width is None:  # a TiffFrame: the size is its key frame's
        page = page.keyframe
        width = page.imagewidth
    return int(width), int(page.imagelength)


def _check_page(page, size: int, path, max_pixels, what: str = "") -> None:
    """Refuse a TIFF page above the size limit, or whose pixel data run past the end of the
    file, before decoding it."""
    check_pixels(path, *_page_size(page), max_pixels, what)
    samples = getattr(page, "samplesperpixel", None)
    if samples is None:
        samples = page.keyframe.samplesperpixel
    if samples > 4:  # gray, gray and alpha, RGB, RGBA: more is no camera image
        raise ImageReadError(f"{path}{what}: not a grey or colour image ({samples} samples "
                             "per pixel)")
    if getattr(page, "imagedepth", 1) > 1:
        raise ImageReadError(f"{path}{what}: not a single 2-D image (a volume of "
                             f"{page.imagedepth} slices)")
    ends = [int(o) + int(n) for o, n in zip(page.dataoffsets, page.databytecounts,
                                                  strict=False) if n]
    if ends and max(ends) > size:
        raise ImageReadError(f"{path}{what}: truncated (the file ends {max(ends) - size} "
                             "bytes before the end of its pixel data)")


def _read_tiff(fh, size: int, head: bytes, path: Path, max_pixels) -> np.ndarray:
    import tifffile

    if head not in _TIFF_MAGIC:
        raise ImageReadError(f"{path}: not a TIFF file (it does not begin with a TIFF header)")
    fh.seek(0)
    try:
        with _quiet_tifffile(), tifffile.TiffFile(fh, name=path.name) as tif:
            if not len(tif.pages):
                raise ImageReadError(f"{path}: the TIFF file holds no image")
            page = tif.pages[0]
            _check_page(page, size, path, max_pixels)
            return page.asarray()
    except ImageReadError:
        raise
    except Exception as exc:  # tifffile raises many types for bad files
        raise ImageReadError(f"{path}: not a readable TIFF image ({_reason(exc)})") from None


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


#: Most frames a cut stack reports as lost beyond those its file size could hold.
_MAX_LOST_FRAMES = 10_000


class _TiffSequence(FrameSequence):
    def __init__(self, path: Path, max_pixels=None):
        self.path = path
        self._max_pixels = max_pixels
        self._tif = None
        self._fh, self._size = open_regular_file(path)
        try:
            with _quiet_tifffile():
                self._open()
        except ImageReadError:
            self.close()
            raise
        except Exception as exc:  # tifffile raises many types for bad files
            self.close()
            raise ImageReadError(f"{path}: not a readable TIFF image ({_reason(exc)})") from None

    def _open(self):
        import tifffile

        path, fh = self.path, self._fh
        head = fh.read(4)
        if head not in _TIFF_MAGIC:
            raise ImageReadError(f"{path}: not a TIFF file (it does not begin with a TIFF header)"
                                 if head else f"{path}: the file is empty")
        fh.seek(0)
        self._tif = tifffile.TiffFile(fh, name=path.name)
        self._pages = len(self._tif.pages)
        if not self._pages:
            raise ImageReadError(f"{path}: the TIFF file holds no image")
        first = self._tif.pages[0]
        meta = self._tif.imagej_metadata or {}
        shaped = self._tif.shaped_metadata if self._tif.is_shaped else None
        if len(first.shape) < 2 or min(first.shape[:2]) < 1:
            raise ImageReadError(f"{path}: not a single 2-D image (its first page has shape "
                                 f"{first.shape})")
        self.n_frames = self._pages
        self.shape = tuple(int(v) for v in first.shape[:2])
        check_pixels(path, *_page_size(first), self._max_pixels,
                     " frame 0" if self._pages > 1 else "")
        self._lost = None  # why frames from self._pages on cannot be read
        self._header_cut = False  # the file ends inside the header of its last page
        said = self._frames_said(meta, shaped, first)
        if said is not None and said[0] > self._pages:
            # A forged header may announce a billion frames: list a bounded number as lost.
            fit = self._size // max(1, first.nbytes) + 1
            self.n_frames = min(said[0], max(self._pages, fit) + _MAX_LOST_FRAMES)
            self._lost = f"truncated (the file ends before this frame; {said[1]})"
            self._said = said[1]
        elif (cut := self._chain_cut()) is not None:
            # Nothing says how many frames were lost: one row says the stack was cut here.
            self.n_frames = self._pages + 1
            self._lost = cut
        self._contiguous = None
        if first.is_contiguous and first.compression == 1 \
                and first.samplesperpixel == 1 and said is not None:
            # ImageJ and tifffile write a stack as one block of pixels, its IFDs after it:
            # cut short, the file keeps its first frames even if not their IFDs.  Whole,
            # its frames are read from the block too (a page object costs more than
            # reading its pixels), when its middle and last pages lie where the block says.
            dtype = first.dtype.newbyteorder(self._tif.byteorder)
            block = (first.dataoffsets[0], first.nbytes, dtype, first.shape)
            if self._lost or self._one_block(block):
                self._contiguous = block
        interval = meta.get("finterval")
        # ImageJ stores the frame interval of a time-lapse; other TIFFs say nothing.
        self._interval = float(interval) if isinstance(interval, (int, float)) and interval > 0 \
            else None

    def _one_block(self, block) -> bool:
        """Whether the pages in the middle and at the end of the stack are where one block
        of pixels from the first page's would put them (their pixels read from it)."""
        offset, nbytes, dtype, shape = block
        if self._pages < 2:
            return False
        for i in sorted({self._pages // 2, self._pages - 1}):
            try:
                page = self._tif.pages[i]
                where = page.dataoffsets[0] if page.is_contiguous else None
                same = (page.compression == 1 and page.shape == shape
                        and page.dtype in (dtype, dtype.newbyteorder("=")))
            except Exception:  # noqa: BLE001 - a damaged page: read page by page
                return False
            if not same or where != offset + i * nbytes:
                return False
        return True

    @staticmethod
    def _frames_said(meta, shaped, first):
        """Frames the file's metadata announce, and where it says so (or None)."""
        images = meta.get("images")
        if isinstance(images, int) and not isinstance(images, bool) and images > 0:
            return images, f"its ImageJ header says {images} frames"
        if shaped:
            shape = shaped[0].get("shape") if isinstance(shaped[0], dict) else None
            page = int(np.prod(first.shape))
            if isinstance(shape, list) and all(isinstance(v, int) and v > 0 for v in shape) \
                    and page and int(np.prod(shape)) % page == 0:
                n = int(np.prod(shape)) // page
                return n, f"its first page says {n} frames"
        return None

    def _chain_cut(self) -> str | None:
        """Why the chain of IFDs stops early (the last one read points to a next one that
        is past the end of the file or cannot be read), or None if it ends as it should."""
        tif = self._tif
        if getattr(tif, "is_ndpi", False):
            return None
        count, entry, offset = ("Q", 20, "Q") if tif.is_bigtiff else ("H", 12, "I")
        order = tif.byteorder
        fh = self._fh
        try:
            fh.seek(tif.pages[self._pages - 1].offset)
            raw = fh.read(struct.calcsize(count))
            (tags,) = struct.unpack(order + count, raw)
            fh.seek(fh.tell() + tags * entry)
            (nxt,) = struct.unpack(order + offset, fh.read(struct.calcsize(offset)))
        except (struct.error, OSError, ValueError):
            self._header_cut = True  # the last frame's own header: its read says so
            return None
        if nxt == 0 or nxt in {p.offset for p in tif.pages}:  # the end, or a loop tifffile saw
            return None
        if nxt + struct.calcsize(count) + 4 * entry > self._size:
            return ("truncated (the file ends before this frame's header: the frames from "
                    "here on are lost)")
        return "corrupt (this frame's header cannot be read: the frames from here on are lost)"

    def frames(self, start=0):
        for i in range(start, self.n_frames):
            t = None if self._interval is None else i * self._interval
            what = f" frame {i}"
            try:
                if self._contiguous is not None:
                    arr = self._read_contiguous(i)
                elif i >= self._pages:
                    raise ImageReadError(f"{self.path}{what}: {self._lost}")
                else:
                    with _quiet_tifffile():
                        page = self._tif.pages[i]
                        _check_page(page, self._size, self.path, self._max_pixels, what)
                        arr = page.asarray()
                yield i, t, _to_gray(np.asarray(arr), f"{self.path}{what}")
            except ImageReadError as exc:
                yield i, t, exc
            except Exception as exc:  # truncated data, bad compression, ...
                why = ("the file ends inside this frame's header" if self._header_cut
                       and i == self._pages - 1 else _reason(exc))
                yield i, t, ImageReadError(f"{self.path}{what}: truncated or corrupt ({why})")

    def _read_contiguous(self, i):
        offset, nbytes, dtype, shape = self._contiguous
        fh = self._fh
        fh.seek(offset + i * nbytes)
        data = fh.read(nbytes)
        if not data:
            raise ImageReadError(f"{self.path} frame {i}: {self._lost}")
        if len(data) < nbytes:
            raise ImageReadError(f"{self.path} frame {i}: truncated (the file ends "
                                 f"{nbytes - len(data)} bytes before the end of this frame; "
                                 f"{self._said})")
        return np.frombuffer(data, dtype).reshape(shape)

    def close(self):
        tif = getattr(self, "_tif", None)
        if tif is not None:
            tif.close()
        fh = getattr(self, "_fh", None)
        if fh is not None:
            fh.close()


class _VideoSequence(FrameSequence):
    def __init__(self, path: Path, max_pixels=None):
        try:
            import av
        except ImportError:
            raise ImageReadError(f"{path}: reading videos needs the optional 'video' extra "
                                 "(pip install 'phasepose[video]')") from None
        self.path = path
        self._av = av
        open_regular_file(path, "a video file")[0].close()  # a FIFO would hang the demuxer
        try:
            self._container = av.open(str(path))
            stream = self._container.streams.video[0]
        except IndexError:
            self.close()
            raise ImageReadError(f"{path}: not a readable video (it holds no video stream)") \
                from None
        except (av.FFmpegError, OSError, ValueError) as exc:
            self.close()
            why = getattr(exc, "strerror", None) or _reason(exc)  # not FFmpeg's error number
            raise ImageReadError(f"{path}: not a readable video ({why})") from None
        ctx = stream.codec_context
        self.shape = (int(ctx.height), int(ctx.width))
        try:
            check_pixels(path, self.shape[1], self.shape[0], max_pixels, " (video frames)")
        except ImageReadError:
            self.close()
            raise
        self.n_frames = int(stream.frames) or None
        fmt = ctx.format.name if ctx.format is not None else ""
        # Keep the camera's depth: 9 to 16-bit formats are read as 16-bit gray.
        deep = any(tag in fmt for tag in ("9", "10", "12", "14", "16"))
        self._gray = "gray16le" if deep else "gray"
        rate = stream.average_rate
        self._interval = 1.0 / float(rate) if rate else None
        # What the container says of its length, to tell a cut file from a short video.
        self._said = None
        if self.n_frames:
            self._said = (self.n_frames, f"its header says {self.n_frames} frames")
        elif self._container.duration and rate:
            seconds = self._container.duration / 1e6
            n = round(seconds * float(rate))
            self._said = (n, f"its header says {seconds:.3g} s at {float(rate):.3g} frames/s, "
                             f"about {n} frames")

    def frames(self, start=0):
        av = self._av
        index = 0
        stream = self._container.streams.video[0]
        t = None
        try:
            for frame in self._container.decode(stream):
                if frame.width * frame.height > self.shape[0] * self.shape[1]:
                    check_pixels(self.path, frame.width, frame.height, None, f" frame {index}")
                t = frame.time
                if t is None and self._interval is not None:
                    t = index * self._interval
                t = None if t is None else float(t)
                if index >= start:
                    yield index, t, frame.to_ndarray(format=self._gray)
                index += 1
        except av.FFmpegError as exc:
            yield index, None, ImageReadError(f"{self.path} frame {index} and after: the "
                                              f"video cannot be decoded further "
                                              f"({_reason(exc)})")
            return
        except ImageReadError as exc:
            yield index, None, exc
            return
        # One frame of slack: a container's duration is rounded.
        if self._said is not None and index < self._said[0] - 1 and index >= start:
            later = None if t is None or self._interval is None else t + self._interval
            yield index, later, ImageReadError(
                f"{self.path} frame {index} and after: truncated (the video ends after "
                f"{index} frame{'s' if index != 1 else ''}; {self._said[1]})")

    def close(self):
        container = getattr(self, "_container", None)
        if container is not None:
            container.close()


def open_sequence(path, *, max_pixels: int | None = None) -> FrameSequence:
    """Open a multi-page TIFF stack or a video to read its frames in order.

    A single-page TIFF is a sequence of one frame.  Videos need the optional
    ``video`` extra (PyAV); frames are converted to gray (8-bit, or 16-bit
    for deeper formats).

    A stack cut short yields, for each frame it announces but no longer
    holds, an :class:`ImageReadError` saying ``truncated``: the frame count
    comes from an ImageJ or tifffile header, else one item tells where the
    chain of pages breaks.  A video that ends before the length its
    container gives yields one such item after its last frame.

    Parameters
    ----------
    path : path-like
        The file (a regular file).
    max_pixels : int, optional
        Largest frame read, width x height; default :data:`MAX_PIXELS`.

    Raises
    ------
    ImageReadError
        If the file is missing, not a regular file, above the size limit, or
        not a readable TIFF or video.
    """
    path = Path(path)
    if path.suffix.lower() in VIDEO_SUFFIXES:
        return _VideoSequence(path, max_pixels)
    return _TiffSequence(path, max_pixels)
