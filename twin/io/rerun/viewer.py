"""The live targets of a recording: whether a viewer can be shown or reached, and starting one.

The recorder streams live only to a viewer that is there: :func:`has_display` says whether a
native viewer could open a window, :func:`reachable` whether something listens at a Rerun URL,
and :func:`spawn_viewer` starts a native viewer on 127.0.0.1 (or finds one already there).
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from urllib.parse import urlparse


def has_display() -> bool:
    """Whether a native viewer can open a window (on Linux: an X11 or Wayland display is set)."""
    if sys.platform != "linux":
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY") or os.environ.get("WAYLAND_SOCKET"))


def reachable(url: str, timeout_s: float = 1.0) -> bool:
    """Whether a TCP connection to the host:port of a ``rerun+http://`` URL succeeds.

    Parameters
    ----------
    url : str
        A viewer's or relay's URL, e.g. ``rerun+http://127.0.0.1:9876/relay`` (port 9876, or
        443 for ``https``, when it names none).
    timeout_s : float
        Longest wait for the connection, s.
    """
    u = urlparse(
        url.replace("rerun+http", "http", 1).replace("rerun+https", "https", 1).replace("rerun://", "http://", 1)
    )
    host = u.hostname or "127.0.0.1"
    port = u.port or (443 if u.scheme == "https" else 9876)
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True
    except OSError:
        return False


def spawn_viewer(port: int, timeout_s: float = 15.0) -> str | None:
    """Start a native viewer listening on 127.0.0.1:``port`` (reuse one already there).

    Unlike ``rr.spawn`` (which binds 0.0.0.0 and prints the viewer's log into the run's
    terminal) the viewer binds 127.0.0.1 only, runs in its own session (it outlives the run)
    and its log is discarded.

    Parameters
    ----------
    port : int
        The viewer's port on 127.0.0.1.
    timeout_s : float
        Longest wait for the viewer to listen, s.

    Returns
    -------
    str or None
        The viewer's URL, or None when it did not come up.
    """
    url = f"rerun+http://127.0.0.1:{port}/relay"
    if reachable(url, 0.2):
        return url
    subprocess.Popen(
        [sys.executable, "-m", "rerun", "--port", str(port), "--bind", "127.0.0.1", "--expect-data-soon"],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if reachable(url, 0.2):
            return url
        time.sleep(0.1)
    return None
