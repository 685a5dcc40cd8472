"""Reliability of the readers and writers (issue 15): oversized and forged images, truncated
stacks and videos, files that are not regular files, messages without raw bytes."""

import io
import os
import struct
import subprocess
import sys
import warnings
import zlib

import numpy as np
import pytest

from phasepose import Pose, render
from phasepose.cli import main
from phasepose.io import ImageReadError, open_sequence, read_image
from phasepose.target import Target

TARGET = Target(bits=12, period=9.0)
TARGET_ARGS = ["--bits", "12", "--period", "9"]


def run_cli(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


# -- forged headers --------------------------------------------------------------------
def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def forged_png(width: int, height: int) -> bytes:
    """A PNG of a few dozen bytes whose header claims ``width`` x ``height`` pixels."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr)
            + _chunk(b"IDAT", zlib.compress(b"\0" * 64)) + _chunk(b"IEND", b""))


def forged_tiff(width: int, height: int, *, data: bytes = b"\0" * 16) -> bytes:
    """A classic little-endian TIFF of one 8-bit page claiming ``width`` x ``height``."""
    entries = [(256, 4, 1, width), (257, 4, 1, height), (258, 3, 1, 8), (259, 3, 1, 1),
               (262, 3, 1, 1), (273, 4, 1, 0), (277, 3, 1, 1), (278, 4, 1, height),
               (279, 4, 1, width * height)]
    ifd_size = 2 + 12 * len(entries) + 4
    data_at = 8 + ifd_size
    ifd = struct.pack("<H", len(entries))
    for tag, kind, count, value in entries:
        value = data_at if tag == 273 else value
        if kind == 3:
            ifd += struct.pack("<HHIHH", tag, kind, count, value, 0)
        else:
            ifd += struct.pack("<HHII", tag, kind, count, value)
    ifd += struct.pack("<I", 0)
    return b"II*\x00" + struct.pack("<I", 8) + ifd + data


def forged_jpeg(width: int, height: int) -> bytes:
    """A real 16 x 16 JPEG whose frame header is patched to claim ``width`` x ``height``."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.zeros((16, 16), np.uint8)).save(buf, format="JPEG")
    data = bytearray(buf.getvalue())
    sof = data.index(b"\xff\xc0")
    data[sof + 5:sof + 9] = struct.pack(">HH", height, width)
    return bytes(data)


@pytest.mark.parametrize("make, name", [(forged_png, "big.png"), (forged_tiff, "big.tif"),
                                        (forged_jpeg, "big.jpg")])
def test_a_forged_huge_header_is_refused_before_decoding(tmp_path, make, name):
    path = tmp_path / name
    path.write_bytes(make(40000, 30000))
    assert path.stat().st_size < 1000
    with pytest.raises(ImageReadError, match=r"is 40000 x 30000 = 1200\.0 Mpx, above the limit"):
        read_image(path)


def test_gif_and_bmp_headers_are_checked_too(tmp_path):
    gif = tmp_path / "big.gif"
    gif.write_bytes(b"GIF89a" + struct.pack("<HH", 60000, 60000) + b"\0" * 20)
    bmp = tmp_path / "big.bmp"
    bmp.write_bytes(b"BM" + b"\0" * 12 + struct.pack("<Iii", 40, 50000, -50000) + b"\0" * 30)
    for path in (gif, bmp):
        with pytest.raises(ImageReadError, match="above the limit"):
            read_image(path)


def test_the_limit_is_an_argument_and_a_module_constant(tmp_path, monkeypatch):
    import phasepose.io as pio

    path = tmp_path / "small.png"
    pio.write_image(path, np.zeros((30, 40), np.uint8))
    assert read_image(path).shape == (30, 40)
    with pytest.raises(ImageReadError, match=r"40 x 30 = 0\.0 Mpx, above the limit"):
        read_image(path, max_pixels=1000)
    monkeypatch.setattr(pio, "MAX_PIXELS", 1000)
    with pytest.raises(ImageReadError, match="above the limit"):
        read_image(path)
    assert read_image(path, max_pixels=1200).shape == (30, 40)


def test_pillow_warns_nothing_between_its_two_limits(tmp_path):
    """144 Mpx is over Pillow's warning (89 Mpx): under a raised limit it must be read (here:
    found truncated) without a DecompressionBombWarning reaching the terminal."""
    path = tmp_path / "warn.png"
    path.write_bytes(forged_png(12000, 12000))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(ImageReadError, match="truncated or corrupt"):
            read_image(path, max_pixels=2 * 10**8)
    assert caught == []


def test_the_whole_target_png_is_a_row_not_a_crash(tmp_path, capsys, monkeypatch):
    """The project's own whole-target PNG (here a smaller one under a smaller limit, same code
    path) in a campaign: the next image is still measured, rc 2, a row with the reason."""
    import phasepose.io as pio

    target_png = tmp_path / "frames" / "a-target.png"
    target_png.parent.mkdir()
    assert run_cli(capsys, "generate", "--bits", "8", "--period", "9", "-o", target_png)[0] == 0
    side = read_image(target_png).shape
    monkeypatch.setattr(pio, "MAX_PIXELS", side[0] * side[1] - 1)
    image = render(TARGET, Pose(30000, 26000, 0.3, 1.2), (400, 400))
    pio.write_image(tmp_path / "frames" / "b-camera.png", image)
    csv = tmp_path / "run.csv"
    code, out, err = run_cli(capsys, "measure", tmp_path / "frames", *TARGET_ARGS,
                             "--csv", csv, "--jobs", "1")
    assert code == 2
    assert "above the limit" in err and "Traceback" not in err
    from phasepose.tables import read_table

    rows = {os.path.basename(r["file"]): r for r in read_table(csv)}
    assert rows["b-camera.png"]["valid"]
    assert not rows["a-target.png"]["valid"]
    assert "above the limit" in rows["a-target.png"]["reason"]


def test_forged_png_through_measure_and_inspect_is_one_line(tmp_path, capsys):
    path = tmp_path / "bomb.png"
    path.write_bytes(forged_png(20000, 20000))
    for command in (["measure", path], ["inspect", path, "-o", tmp_path / "i.png"]):
        code, out, err = run_cli(capsys, *command, *TARGET_ARGS)
        assert code == 2
        assert err.count("\n") == 1 and "20000 x 20000 = 400.0 Mpx" in err, err


def test_a_video_frame_size_is_checked_at_open(tmp_path):
    path = _video(tmp_path / "v.mkv", 3)
    with pytest.raises(ImageReadError, match=r"128 x 128 = 0\.0 Mpx, above the limit"):
        open_sequence(path, max_pixels=1000)


# -- truncated stacks and videos -------------------------------------------------------
def _frames(n, size=256):
    return np.array([np.rint(render(TARGET, Pose(30000 + 5 * i, 26000, 0.3, 1.2), (size, size))
                             * 4000).astype(np.uint16) for i in range(n)])


def _cut(path, fraction):
    data = path.read_bytes()
    path.write_bytes(data[:int(len(data) * fraction)])


def test_a_plain_tifffile_stack_cut_short_says_which_frames_are_lost(tmp_path):
    import tifffile

    path = tmp_path / "plain.tif"
    tifffile.imwrite(path, _frames(6))  # default output: no ImageJ metadata
    _cut(path, 0.55)
    with open_sequence(path) as seq:
        assert seq.n_frames == 6
        items = list(seq.frames())
    assert [i for i, _, _ in items] == list(range(6))
    read = [i for i, _, im in items if not isinstance(im, ImageReadError)]
    lost = [str(im) for _, _, im in items if isinstance(im, ImageReadError)]
    assert read == [0, 1, 2]
    assert len(lost) == 3 and all("truncated" in m for m in lost)
    np.testing.assert_array_equal(items[2][2], _frames(3)[2])


def test_a_compressed_stack_cut_short_gives_truncated_rows(tmp_path):
    import tifffile

    path = tmp_path / "zip.tif"
    tifffile.imwrite(path, _frames(4, 128), compression="zlib", photometric="minisblack")
    _cut(path, 0.6)
    with open_sequence(path) as seq:
        items = list(seq.frames())
    assert len(items) == 4
    assert any(isinstance(im, ImageReadError) and "truncated" in str(im) for _, _, im in items)


def test_a_page_by_page_stack_without_metadata_cut_short_says_so(tmp_path):
    """Pages written one at a time, with no shape anywhere: only the chain of IFDs tells."""
    import tifffile

    path = tmp_path / "pages.tif"
    frames = _frames(5, 128)
    with tifffile.TiffWriter(path) as tw:
        for f in frames:
            tw.write(f, metadata=None, contiguous=False)
    data = path.read_bytes()
    with tifffile.TiffFile(path) as tif:
        third = tif.pages[2].offset
    for cut, good, lost in ((third + 10, [0, 1], [2]), (third - 100, [0], [1, 2])):
        # Cut inside the header of frame 2, then inside the pixels of frame 1.
        path.write_bytes(data[:cut])
        with open_sequence(path) as seq:
            items = list(seq.frames())
        assert [i for i, _, im in items if not isinstance(im, ImageReadError)] == good
        bad = [(i, str(im)) for i, _, im in items if isinstance(im, ImageReadError)]
        assert [i for i, _ in bad] == lost
        assert all("truncated" in m for _, m in bad), bad


def test_a_single_page_tiff_cut_short_is_truncated(tmp_path):
    import tifffile

    path = tmp_path / "one.tif"
    tifffile.imwrite(path, _frames(1, 128)[0])
    _cut(path, 0.5)
    with pytest.raises(ImageReadError, match="truncated"):
        read_image(path)


def test_a_truncated_plain_stack_through_measure_exits_2(tmp_path, capsys):
    import tifffile

    path = tmp_path / "plain.tif"
    tifffile.imwrite(path, _frames(6, 400))
    _cut(path, 0.55)
    csv = tmp_path / "run.csv"
    code, out, err = run_cli(capsys, "measure", path, *TARGET_ARGS, "--csv", csv, "--jobs", "1")
    assert code == 2
    from phasepose.tables import read_table

    rows = read_table(csv)
    assert len(rows) == 6
    assert sum(r["valid"] for r in rows) == 3
    assert all(r["reason"].startswith("unreadable") and "truncated" in r["reason"]
               for r in rows if not r["valid"])


def _video(path, n, size=128):
    av = pytest.importorskip("av")
    frames = _frames(n, size)
    with av.open(str(path), "w") as c:
        s = c.add_stream("mpeg4", rate=10)
        s.width = s.height = size
        s.pix_fmt = "yuv420p"
        for f in frames:
            fr = av.VideoFrame.from_ndarray((f >> 4).astype(np.uint8), format="gray")
            for p in s.encode(fr.reformat(format="yuv420p")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    return path


def test_a_cut_video_says_it_ended_early(tmp_path):
    path = _video(tmp_path / "v.mkv", 6)
    with open_sequence(path) as seq:
        whole = list(seq.frames())
    assert len(whole) == 6 and not any(isinstance(im, ImageReadError) for _, _, im in whole)
    _cut(path, 0.6)
    with open_sequence(path) as seq:
        items = list(seq.frames())
    assert 1 <= len(items) < 6
    last = items[-1][2]
    assert isinstance(last, ImageReadError) and "truncated" in str(last)
    assert "about 6 frames" in str(last)


# -- not regular files, raw bytes --------------------------------------------------------
def test_devices_and_fifos_are_refused_without_reading(tmp_path):
    zero = tmp_path / "zero.png"
    zero.symlink_to("/dev/zero")
    fifo = tmp_path / "fifo.png"
    os.mkfifo(fifo)
    with pytest.raises(ImageReadError, match="character device"):
        read_image(zero)
    with pytest.raises(ImageReadError, match="FIFO"):
        read_image(fifo)
    with pytest.raises(ImageReadError, match="FIFO"):
        open_sequence(tmp_path / "fifo.png")
    os.rename(fifo, tmp_path / "fifo.mkv")
    pytest.importorskip("av")
    with pytest.raises(ImageReadError, match="FIFO"):
        open_sequence(tmp_path / "fifo.mkv")


def test_a_fifo_input_does_not_hang_the_command(tmp_path):
    fifo = tmp_path / "f.png"
    os.mkfifo(fifo)
    for command in (["measure", str(fifo)], ["measure", str(tmp_path / "x.png"), "--target",
                                             str(fifo)]):
        done = subprocess.run([sys.executable, "-m", "phasepose.cli", *command, *(
            TARGET_ARGS if "--target" not in command else [])], capture_output=True,
            text=True, timeout=60)
        assert done.returncode == 2
        assert done.stderr.count("\n") == 1 and "FIFO" in done.stderr, done.stderr


def test_messages_name_the_problem_not_raw_bytes(tmp_path):
    path = tmp_path / "tops.tif"
    path.write_bytes(b"TOPS and more")
    with pytest.raises(ImageReadError) as info:
        read_image(path)
    assert "b'" not in str(info.value) and "TIFF header" in str(info.value)
    with pytest.raises(ImageReadError) as info:
        open_sequence(path)
    assert "b'" not in str(info.value)


def test_a_header_announcing_a_billion_frames_lists_a_bounded_number(tmp_path):
    import tifffile

    path = tmp_path / "forged.tif"
    tifffile.imwrite(path, np.zeros((2, 64, 64), np.uint16), metadata=None,
                     description='{"shape": [100000000, 64, 64]}', photometric="minisblack")
    with open_sequence(path) as seq:
        assert 2 < seq.n_frames <= 20000
        items = list(seq.frames())
    assert len(items) == seq.n_frames
    assert all(isinstance(im, ImageReadError) and "100000000 frames" in str(im)
               for _, _, im in items[2:])


def test_tiff_pages_of_many_samples_or_no_pixels_are_refused_before_decoding(tmp_path):
    import tifffile

    path = tmp_path / "samples.tif"
    tifffile.imwrite(path, np.zeros((8, 8, 6), np.uint8), photometric="minisblack",
                     planarconfig="contig")
    with pytest.raises(ImageReadError, match="6 samples per pixel"):
        read_image(path)


def test_an_unreadable_video_is_named_in_words(tmp_path):
    path = _video(tmp_path / "v.mp4", 3)
    _cut(path, 0.5)  # an MP4 keeps its index at the end: cut, it cannot be opened
    with pytest.raises(ImageReadError, match="not a readable video") as info:
        open_sequence(path)
    assert "Errno" not in str(info.value) and "\n" not in str(info.value)
