import pytest


@pytest.fixture(scope="package", autouse=True)
def local_ray():
    """One local Ray (2 CPUs) for the package: the commands' `--ray local` join it instead of starting their own
    (the killed-run test starts its own, in a process of its own)."""
    pytest.importorskip("ray")
    from reefmap.cluster import ray_session

    with ray_session("local", num_cpus=2) as resources:
        yield resources
