"""Image decoding: a decompression bomb is a clear error naming the file (a skipped frame in a run)."""

import struct
import zlib

import numpy as np
import pytest
from PIL import Image

from reefmap.io.dataset import read_png
from reefmap.io.frame_source import read_image_rgb
from reefmap.io.image_file import MAX_IMAGE_PIXELS, decode_image_file


def _bomb(path, width=30000, height=30000):
    """A PNG of a few bytes whose header claims width x height pixels (an 873 KB file of zeros expands so)."""
    Image.fromarray(np.zeros((8, 8), np.uint8)).save(path)
    data = bytearray(path.read_bytes())
    ihdr = 8 + 8  # signature, then the IHDR chunk's length and type
    data[ihdr : ihdr + 8] = struct.pack(">II", width, height)
    crc = zlib.crc32(bytes(data[ihdr - 4 : ihdr + 13]))
    data[ihdr + 13 : ihdr + 17] = struct.pack(">I", crc)
    path.write_bytes(bytes(data))
    return path


def test_a_decompression_bomb_is_refused_before_decoding(tmp_path):
    bomb = _bomb(tmp_path / "bomb.png")
    for read in (read_png, read_image_rgb):
        with pytest.raises(ValueError, match=r"bomb\.png: image too large"):
            read(bomb)
    with open(bomb, "rb") as handle, pytest.raises(ValueError, match="message: image too large"):
        decode_image_file(handle, "message", rgb=True)
    # one below PIL's own limit, above reefmap's: refused from the header alike
    with pytest.raises(ValueError, match=r"image too large, 9000x9000 pixels"):
        read_png(_bomb(tmp_path / "big.png", 9000, 9000))
    assert 9000 * 9000 > MAX_IMAGE_PIXELS


def test_images_decode_as_stored_or_as_rgb(tmp_path):
    grey = np.arange(48, dtype=np.uint8).reshape(6, 8)
    Image.fromarray(grey).save(tmp_path / "g.png")
    np.testing.assert_array_equal(read_png(tmp_path / "g.png"), grey)
    assert read_image_rgb(tmp_path / "g.png").shape == (6, 8, 3)
    (tmp_path / "t.png").write_bytes((tmp_path / "g.png").read_bytes()[:40])
    with pytest.raises(ValueError, match=r"t\.png: corrupt image"):
        read_png(tmp_path / "t.png")
