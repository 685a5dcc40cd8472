"""The one image reader and writer."""

import numpy as np
import pytest
from PIL import Image

from phasepose.io import ImageReadError, read_image, write_image


@pytest.mark.parametrize("ext", ["png", "tif"])
@pytest.mark.parametrize("dtype, top", [(np.uint8, 255), (np.uint16, 4095), (np.uint16, 65535)])
def test_round_trip_8_and_16_bit(tmp_path, ext, dtype, top):
    rng = np.random.default_rng(1)
    image = rng.integers(0, top + 1, (37, 53)).astype(dtype)
    path = tmp_path / f"i.{ext}"
    write_image(path, image)
    back = read_image(path)
    assert back.dtype == dtype and np.array_equal(back, image)


def test_colour_is_converted_to_gray(tmp_path):
    rgb = np.zeros((10, 12, 3), np.uint8)
    rgb[..., 0] = 100
    rgb[..., 1] = 200
    path = tmp_path / "c.png"
    Image.fromarray(rgb).save(path)
    gray = read_image(path)
    assert gray.shape == (10, 12)
    assert np.all(gray == round(0.299 * 100 + 0.587 * 200))


def test_float_images_are_scaled(tmp_path):
    path = tmp_path / "f.png"
    write_image(path, np.linspace(0, 1, 100).reshape(10, 10), bit_depth=8)
    back = read_image(path)
    assert back.dtype == np.uint8 and back.min() == 0 and back.max() == 255


@pytest.mark.parametrize("content, match", [
    (b"", "empty"),
    (b"not an image at all", "not an image"),
    (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\x00\x00", "truncated|not an image"),
    (b"II*\x00garbage", "TIFF"),
])
def test_unreadable_files(tmp_path, content, match):
    path = tmp_path / "bad.png"
    path.write_bytes(content)
    with pytest.raises(ImageReadError, match=match):
        read_image(path)


def test_missing_file_and_folder(tmp_path):
    with pytest.raises(ImageReadError, match="cannot be read"):
        read_image(tmp_path / "nope.png")
    with pytest.raises(ImageReadError, match="folder"):
        read_image(tmp_path)


def test_write_errors_leave_nothing(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        write_image(tmp_path / "no" / "a.png", np.zeros((4, 4), np.uint8))
    with pytest.raises(ValueError, match="use .png"):
        write_image(tmp_path / "a.bmp", np.zeros((4, 4), np.uint8))
    with pytest.raises(ValueError, match="2-D"):
        write_image(tmp_path / "a.png", np.zeros(4, np.uint8))
    with pytest.raises(ValueError, match="16 bits"):
        write_image(tmp_path / "a.png", np.full((4, 4), 70000))
    assert list(tmp_path.iterdir()) == []
