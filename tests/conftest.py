import os

import numpy as np
import pytest
from hypothesis import settings

# `make test` draws the same examples on every run (each property's seed is a hash of the test), so that CI
# passes or fails by the code alone; HYPOTHESIS_PROFILE=explore draws new ones, and more, to look for cases the
# fixed ones miss.
settings.register_profile("ci", max_examples=60, deadline=None, derandomize=True)
settings.register_profile("explore", max_examples=400, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


def random_rotation(rng: np.random.Generator, max_angle_rad: float = np.pi):
    """A random rotation from axis-angle (never from a random 3x3 matrix)."""
    from reefmap.geometry.rotations import matrix_from_axis_angle

    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    return matrix_from_axis_angle(axis * rng.uniform(0, max_angle_rad))


def pytest_configure(config: pytest.Config) -> None:
    """Each pytest-xdist worker (`make test`: one per core) computes on one thread: two workers of two PyTorch
    and numba threads each on two cores wait on each other. Commands a test starts as processes keep the
    machine's threads, and the kernels' parallel loops run the same code on one thread."""
    if os.environ.get("PYTEST_XDIST_WORKER"):
        import numba
        import torch

        torch.set_num_threads(1)
        numba.set_num_threads(1)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Groups for pytest-xdist's `--dist loadgroup` (`make test`): a file's tests run on one worker, so that its
    module fixtures are made once, and the Ray tests share one worker and its one local Ray."""
    for item in items:
        path = item.nodeid.split("::", 1)[0]
        item.add_marker(pytest.mark.xdist_group("cluster" if path.startswith("tests/cluster/") else path))
