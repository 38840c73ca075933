"""A cluster address is tried before Ray is: nothing listening is a one-line error at once (Ray would retry for
minutes), and a failed connect to an address given outright names Ray's token authentication."""

from __future__ import annotations

import os
import socket
import subprocess
import sys

import pytest

pytest.importorskip("ray")

from reefmap.cluster.reach import AUTH_HINT, auth_hint, cluster_endpoint, unreachable_reason


def _closed_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.mark.parametrize(
    ("address", "endpoint"),
    [
        ("10.0.0.7:6379", ("10.0.0.7", 6379)),
        ("head.example:6379", ("head.example", 6379)),
        ("ray://10.0.0.7:10001", ("10.0.0.7", 10001)),
        ("[::1]:6379", ("::1", 6379)),
        ("auto", None),
        ("local", None),
        ("head.example", None),
        ("head.example:port", None),
        (":6379", None),
    ],
)
def test_the_host_and_port_of_an_address(address, endpoint):
    assert cluster_endpoint(address) == endpoint


def test_a_listening_port_is_reachable_and_a_closed_one_is_not():
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen()
        assert unreachable_reason(f"127.0.0.1:{server.getsockname()[1]}") is None
    port = _closed_port()
    reason = unreachable_reason(f"127.0.0.1:{port}")
    assert reason is not None and f"nothing answers at 127.0.0.1:{port}" in reason
    assert unreachable_reason("auto") is None  # left to Ray


def test_the_token_hint_only_where_ray_would_not_send_the_token(monkeypatch):
    monkeypatch.delenv("RAY_AUTH_MODE", raising=False)
    assert auth_hint("10.0.0.7:6379") == f" ({AUTH_HINT})"
    assert auth_hint("auto") == ""
    monkeypatch.setenv("RAY_AUTH_MODE", "token")
    assert auth_hint("10.0.0.7:6379") == ""


@pytest.mark.parametrize("how", ["address", "RAY_ADDRESS"])
def test_a_session_at_an_address_where_nothing_listens_fails_at_once_in_one_line(how):
    port = _closed_port()
    address = f"127.0.0.1:{port}" if how == "address" else "auto"
    code = (
        "import sys\nfrom reefmap.cluster import ray_session\ntry:\n    with ray_session(sys.argv[1]):\n"
        "        print('connected')\nexcept ValueError as exc:\n    print(exc)\n"
    )
    env = {"RAY_ADDRESS": f"127.0.0.1:{port}"} if how == "RAY_ADDRESS" else {}
    # without the probe Ray retries such an address for about 14 minutes: the timeout only stops a hang
    done = subprocess.run(
        [sys.executable, "-c", code, address],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, **env},
    )
    lines = done.stdout.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith(f"--ray {address}: cannot reach the cluster: nothing answers at ")
    assert lines[0].endswith(f":{port} (Connection refused)")
