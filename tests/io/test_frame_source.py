"""Image folders as frame sources: what image_times.csv may name."""

import numpy as np
import pytest
from PIL import Image


def test_image_times_may_only_name_images_of_the_folder(tmp_path):
    from reefmap.io.frame_source import ImageFolderSource

    folder = tmp_path / "images"
    folder.mkdir()
    Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(folder / "a.png")
    Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(tmp_path / "outside.png")
    for name in ("../outside.png", str(tmp_path / "outside.png")):
        (folder / "image_times.csv").write_text(f"file,stamp_ns\na.png,1\n{name},2\n")
        with pytest.raises(ValueError, match=r"line 3: .* is not an image of"):
            ImageFolderSource(folder, pose_log=None)
    (folder / "image_times.csv").write_text("file,stamp_ns\na.png,1\n")
    assert len(ImageFolderSource(folder, pose_log=None)) == 1
