"""Property-based fuzzing of the input readers (issue 15): the target descriptor parser and
the image readers (random and mutated PNG, TIFF and JPEG bytes, headers claiming huge
sizes).

Invariants: a reader returns its result or raises ``ValueError`` (``ImageReadError`` for
images) with a short one-line message naming the problem in words, never another exception
and never raw file bytes; through the command line, exit status 2 with exactly one line on
standard error.  Runs derandomized (the same examples on every run, so CI is reproducible),
in about 15 s.
"""

import io
import json
import pickle
import struct
import tempfile
import zlib
from pathlib import Path

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from phasepose.cli import main  # noqa: E402
from phasepose.io import ImageReadError, open_sequence, read_image, write_image  # noqa: E402
from phasepose.target import Target  # noqa: E402

FUZZ = settings(deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def fuzz(examples: int):
    """The fuzzing settings with this many examples."""
    return settings(FUZZ, max_examples=examples)

#: Frames above this are refused from the header, so that a mutated header cannot make a
#: fuzzed decoder allocate much: the same check as at the default limit, only smaller.
SMALL = 1 << 18
def has_bytes_literal(text: str) -> bool:
    """A bytes literal as Python prints one, b'..' or b"..", outside the quoted strings
    of the message (a dict key ':b' printed as {':b': None} is not one, nor "fb'" in a word)."""
    quote = None
    for i, ch in enumerate(text):
        if quote is not None:
            if ch == quote and text[i - 1] != "\\":
                quote = None
        elif ch in "'\"":
            if i >= 1 and text[i - 1] == "b" and (i == 1 or not (text[i - 2].isalnum()
                                                              or text[i - 2] in "_\\")):
                return True
            quote = ch
    return False


def test_the_bytes_literal_check():
    assert has_bytes_literal("bad header=b'TOPS'") and has_bytes_literal("b'x'")
    assert not has_bytes_literal("got {':b': None}") and not has_bytes_literal("a herb'")


def assert_one_line(exc: BaseException, limit: int = 600):
    text = str(exc)
    assert text and "\n" not in text and "\r" not in text, repr(text)
    assert len(text) <= limit, len(text)
    assert not has_bytes_literal(text), text


# -- the descriptor reader ---------------------------------------------------------------
scalars = st.one_of(st.none(), st.booleans(), st.integers(), st.integers(-30, 30),
                    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=20))
trees = st.recursive(scalars, lambda kids: st.one_of(
    st.lists(kids, max_size=5), st.dictionaries(st.text(max_size=8), kids, max_size=5)),
    max_leaves=30)
KEYS = ("codeDepth", "codeSize", "period", "unit", "dotSize", "regionOfInterest",
        "description", "author", "date")
GOOD = {"codeDepth": 12, "period": 9.0, "unit": "µm"}
descriptors = st.one_of(
    trees,
    st.dictionaries(st.sampled_from(KEYS) | st.text(max_size=6), trees, max_size=9)
    .map(lambda d: {"MegarenaPattern": d}),
    st.dictionaries(st.sampled_from(KEYS), trees, max_size=4)
    .map(lambda d: {"MegarenaPattern": {**GOOD, **d}}),
    st.tuples(st.sampled_from(["regionOfInterest"]),
              st.lists(st.one_of(scalars, st.lists(scalars, max_size=2)), max_size=6))
    .map(lambda kv: {"MegarenaPattern": {**GOOD, kv[0]: kv[1]}}),
)


def check_descriptor(data):
    try:
        target = Target.from_descriptor(data)
    except ValueError as exc:
        assert type(exc) is ValueError
        assert_one_line(exc)
        return None
    # What is accepted can be written back, read again and sent to a worker.
    text = json.dumps(target.to_descriptor(), allow_nan=True)
    again = Target.from_descriptor(json.loads(text))
    assert json.dumps(again.to_descriptor(), allow_nan=True) == text
    assert json.dumps(pickle.loads(pickle.dumps(target)).to_descriptor(), allow_nan=True) == text
    return target


@fuzz(400)
@given(descriptors)
def test_fuzz_descriptor_trees(data):
    check_descriptor(data)


@fuzz(60)
@given(st.integers(1, 20000), st.sampled_from(["[", '{"a":', '{"MegarenaPattern":']))
def test_fuzz_descriptor_nesting(depth, opener):
    closer = {"[": "]", '{"a":': "}", '{"MegarenaPattern":': "}"}[opener]
    text = opener * depth + "1" + closer * depth
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "deep.json"
        path.write_text(text)
        try:
            Target.load(path)
        except ValueError as exc:
            assert type(exc) is ValueError
            assert_one_line(exc)


@fuzz(150)
@given(st.binary(max_size=300) | descriptors.map(lambda d: json.dumps(d).encode()),
       st.integers(0, 300))
def test_fuzz_descriptor_files(raw, cut):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "t.json"
        path.write_bytes(raw[:cut] if cut < len(raw) and cut % 3 == 0 else raw)
        try:
            Target.load(path)
        except ValueError as exc:
            assert type(exc) is ValueError
            assert_one_line(exc)


# -- the image readers -------------------------------------------------------------------
def _seed_images() -> dict:
    """Small real files of each format: the material the mutations start from."""
    import tifffile
    from PIL import Image

    rng = np.random.default_rng(1)
    gray8 = rng.integers(0, 255, (24, 32), dtype=np.uint8)
    gray16 = rng.integers(0, 4095, (20, 16), dtype=np.uint16)
    out = {}
    for name, arr in (("png8", gray8), ("png16", gray16)):
        buf = io.BytesIO()
        Image.fromarray(arr).save(buf, format="PNG")
        out[name] = (buf.getvalue(), ".png")
    buf = io.BytesIO()
    Image.fromarray(gray8).save(buf, format="JPEG", quality=80)
    out["jpeg"] = (buf.getvalue(), ".jpg")
    buf = io.BytesIO()
    Image.fromarray(np.dstack([gray8] * 3)).save(buf, format="JPEG")
    out["jpeg-rgb"] = (buf.getvalue(), ".jpg")
    for name, kw in (("tiff", {}), ("tiff-zlib", {"compression": "zlib"}),
                     ("tiff-big", {"bigtiff": True})):
        buf = io.BytesIO()
        tifffile.imwrite(buf, gray16, **kw)
        out[name] = (buf.getvalue(), ".tif")
    buf = io.BytesIO()
    tifffile.imwrite(buf, np.stack([gray16] * 3), photometric="minisblack")
    out["tiff-stack"] = (buf.getvalue(), ".tif")
    return out


SEEDS = _seed_images()


def _huge_header(data: bytes, name: str, width: int, height: int) -> bytes:
    """The seed file with its header's size fields set to ``width`` x ``height``."""
    data = bytearray(data)
    if name.startswith("png"):
        data[16:24] = struct.pack(">II", width, height)
        data[29:33] = struct.pack(">I", zlib.crc32(bytes(data[12:29])))  # a valid CRC
    elif name.startswith("jpeg"):
        sof = data.index(b"\xff\xc0")
        data[sof + 5:sof + 9] = struct.pack(">HH", height & 0xFFFF, width & 0xFFFF)
    else:
        import tifffile

        with tifffile.TiffFile(io.BytesIO(bytes(data))) as tif:
            tags = tif.pages[0].tags
            fmt = "<Q" if tif.is_bigtiff else "<I"
            for code, value in ((256, width), (257, height)):
                tag = tags[code]
                if tag.dtype in (3,):  # SHORT: 2 bytes in place
                    data[tag.valueoffset:tag.valueoffset + 2] = struct.pack("<H", value & 0xFFFF)
                else:
                    size = struct.calcsize(fmt) if tag.dtype == 16 else 4
                    data[tag.valueoffset:tag.valueoffset + size] = struct.pack(
                        fmt if size == 8 else "<I", value & (2**(8 * size) - 1))
    return bytes(data)


def _mutate(data: bytes, edits) -> bytes:
    data = bytearray(data)
    for kind, where, value in edits:
        if not data:
            break
        i = where % len(data)
        if kind == 0:
            data[i] = value
        elif kind == 1:
            del data[i:]
        elif kind == 2:
            data[i:i] = bytes([value]) * (1 + value % 7)
        else:
            data[i:i + 4] = struct.pack("<I", value * 0x01010101)
    return bytes(data)


def check_read(data: bytes, suffix: str):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"fuzz{suffix}"
        path.write_bytes(data)
        try:
            image = read_image(path, max_pixels=SMALL)
        except ImageReadError as exc:
            assert_one_line(exc)
        else:
            assert image.ndim == 2 and image.size <= SMALL
        if suffix == ".tif":
            try:
                seq = open_sequence(path, max_pixels=SMALL)
            except ImageReadError as exc:
                assert_one_line(exc)
                return
            with seq:
                for _, _, item in seq.frames():
                    if isinstance(item, ImageReadError):
                        assert_one_line(item)
                    else:
                        assert item.ndim == 2


edits = st.lists(st.tuples(st.integers(0, 3), st.integers(0, 10**6), st.integers(0, 255)),
                 min_size=1, max_size=4)


@fuzz(400)
@given(st.sampled_from(sorted(SEEDS)), edits)
def test_fuzz_mutated_images(name, changes):
    data, suffix = SEEDS[name]
    check_read(_mutate(data, changes), suffix)


@fuzz(80)
@given(st.sampled_from(sorted(SEEDS)), st.integers(1, 2**32 - 1), st.integers(1, 2**32 - 1))
def test_fuzz_headers_claiming_huge_sizes(name, width, height):
    data, suffix = SEEDS[name]
    forged = _huge_header(data, name, width, height)
    check_read(forged, suffix)
    if name.startswith("png") and width * height > SMALL:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "huge.png"
            path.write_bytes(forged)
            with pytest.raises(ImageReadError, match="above the limit"):
                read_image(path, max_pixels=SMALL)


@fuzz(200)
@given(st.sampled_from([b"", b"\x89PNG\r\n\x1a\n", b"II*\x00", b"MM\x00*", b"II+\x00",
                        b"\xff\xd8\xff", b"GIF89a", b"BM", b"RIFF\0\0\0\0WEBP"]),
       st.binary(max_size=200), st.sampled_from([".png", ".tif", ".jpg", ".gif", ".bmp"]))
def test_fuzz_random_bytes(prefix, body, suffix):
    check_read(prefix + body, suffix)


def test_the_seeds_are_read(tmp_path):
    """The mutations start from files that are read whole (else they test nothing)."""
    for name, (data, suffix) in SEEDS.items():
        path = tmp_path / f"{name}{suffix}"
        path.write_bytes(data)
        assert read_image(path).ndim == 2, name


# -- through the command line ------------------------------------------------------------
@fuzz(20)
@given(st.sampled_from(sorted(SEEDS)), edits, st.sampled_from(["measure", "inspect"]))
def test_fuzz_the_command_line_says_one_line(name, changes, command):
    import contextlib

    data, suffix = SEEDS[name]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"in{suffix}"
        path.write_bytes(_mutate(data, changes))
        err = io.StringIO()
        args = [command, str(path), "--bits", "12", "--period", "9"]
        args += ["--jobs", "1", "--json"] if command == "measure" else ["-o", f"{tmp}/i.png"]
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            code = main(args)
    lines = err.getvalue().splitlines()
    # A frame that still decodes is measured (not valid: 1); anything else is refused (2),
    # in one line: measure says one per unreadable frame of a stack, each naming it.
    assert code in (1, 2), (code, lines)
    if code == 2:
        assert lines and all(ln.startswith(f"phasepose: {path}") for ln in lines), lines
        assert len(lines) == 1 or (command == "measure" and all(" frame " in ln
                                                                 for ln in lines)), lines
    else:
        assert lines == []


@fuzz(25)
@given(descriptors)
def test_fuzz_descriptors_through_the_command_line(data):
    import contextlib

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "t.json"
        path.write_text(json.dumps(data), encoding="utf-8")
        image = Path(tmp) / "a.png"
        write_image(image, np.zeros((70, 70), np.uint8))
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            code = main(["measure", str(image), "--target", str(path), "--jobs", "1", "--json"])
    text = err.getvalue()
    if check_descriptor(data) is None:
        assert code == 2 and text.count("\n") == 1 and text.startswith("phasepose: "), text
    else:
        assert code == 1 and text == ""  # a black image: measured, not valid
