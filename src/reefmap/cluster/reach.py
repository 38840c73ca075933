"""Whether a Ray cluster's address answers, asked before Ray is: Ray's own connect to an address where nothing
listens retries for about 14 minutes (20 tries, each waiting some 40 s for the connection), so a mistyped head
address or a cluster that is gone would hang the command. A head's GCS port answers a TCP connect within
milliseconds when it is up; nothing at all answers when it is not.
"""

from __future__ import annotations

import os
import socket

__all__ = ["AUTH_HINT", "PROBE_TIMEOUT_S", "auth_hint", "cluster_endpoint", "unreachable_reason"]

PROBE_TIMEOUT_S = 5.0
"""How long a TCP connect to the head may take before the address counts as unreachable, seconds."""

AUTH_HINT = (
    "if the cluster uses token authentication (Ray's default), set RAY_AUTH_MODE=token here, with its token in "
    "~/.ray/auth_token, RAY_AUTH_TOKEN or RAY_AUTH_TOKEN_PATH"
)


def cluster_endpoint(address: str) -> tuple[str, int] | None:
    """(host, port) of a "HOST:PORT" or "ray://HOST:PORT" address ("[::1]:PORT" for IPv6); None for "local",
    "auto" or anything without a port (left to Ray to read or refuse)."""
    text = address.removeprefix("ray://")
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit():
        return None
    return host.strip("[]"), int(port)


def unreachable_reason(address: str, timeout_s: float = PROBE_TIMEOUT_S) -> str | None:
    """Why nothing answers at `address`'s host and port (one line), None when something does or the address has
    no port to try (`cluster_endpoint`)."""
    endpoint = cluster_endpoint(address)
    if endpoint is None:
        return None
    try:
        with socket.create_connection(endpoint, timeout=timeout_s):
            return None
    except TimeoutError:
        return f"no answer from {endpoint[0]}:{endpoint[1]} within {timeout_s:g} s"
    except OSError as exc:
        return f"nothing answers at {endpoint[0]}:{endpoint[1]} ({exc.strerror or exc})"


def auth_hint(address: str) -> str:
    """What to add to a failed connect to an explicit address: Ray sends its token to a cluster found with "auto"
    but to an address given outright only when RAY_AUTH_MODE says so; empty where that does not apply."""
    if cluster_endpoint(address) is None or os.environ.get("RAY_AUTH_MODE"):
        return ""
    return f" ({AUTH_HINT})"
