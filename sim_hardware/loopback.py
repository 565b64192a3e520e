"""The one way the simulated rig's servers listen: TCP on 127.0.0.1 only (never another
interface), on a free port chosen by the system."""
from __future__ import annotations

import socket


def listen_on_loopback(backlog: int) -> tuple[socket.socket, int]:
    """A listening TCP socket bound to 127.0.0.1 on a free port, and that port."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    s.bind(("127.0.0.1", 0))
    s.listen(backlog)
    return s, s.getsockname()[1]
