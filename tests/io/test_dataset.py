"""Dataset folders: metadata.json that is not what a dataset needs is one error naming the file."""

import pytest


@pytest.mark.parametrize(
    ("metadata", "match"),
    [
        ("[1, 2]", "expected a JSON object, got list"),
        ('{"format": "reefmap-dataset/1"}', "'frames' must be a count of frames, got None"),
        ('{"format": "reefmap-dataset/1", "frames": "3"}', "'frames' must be a count"),
    ],
)
def test_bad_metadata_is_one_error_naming_the_file(tmp_path, metadata, match):
    from reefmap.io.dataset import DATASET_FORMAT, DatasetReader

    (tmp_path / "metadata.json").write_text(metadata.replace("reefmap-dataset/1", DATASET_FORMAT))
    with pytest.raises(ValueError, match=f"metadata.json: {match}"):
        DatasetReader(tmp_path)


def test_metadata_without_a_mounting_names_it(tmp_path):
    from reefmap.io.dataset import DATASET_FORMAT, DatasetReader

    (tmp_path / "metadata.json").write_text(f'{{"format": "{DATASET_FORMAT}", "frames": 0}}')
    with pytest.raises(ValueError, match="no 'base_from_sensor'"):
        DatasetReader(tmp_path).base_from_sensor()
    (tmp_path / "metadata.json").write_text(f'{{"format": "{DATASET_FORMAT}", "frames": 0, "base_from_sensor": [1]}}')
    with pytest.raises(ValueError, match="bad 'base_from_sensor'"):
        DatasetReader(tmp_path).base_from_sensor()
