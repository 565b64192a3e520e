"""How a simulated server thread is stopped: a pipe its ``select()`` waits on beside its own
file descriptors, written once by :meth:`StopPipe.stop_thread` (a thread blocked in
``select()`` cannot be interrupted otherwise)."""
from __future__ import annotations

import os
import select
import threading


class StopPipe:
    """``fd`` is readable once a stop was asked."""

    def __init__(self) -> None:
        self.fd, self._w = os.pipe()

    def is_set(self) -> bool:
        return bool(select.select([self.fd], [], [], 0)[0])

    def wait(self, timeout_s: float) -> None:
        """Sleep up to ``timeout_s`` (wall s), less when a stop is asked meanwhile."""
        select.select([self.fd], [], [], timeout_s)

    def stop_thread(self, thread: threading.Thread, join_s: float = 2.0) -> None:
        """Ask the stop, join ``thread`` (at most ``join_s`` wall s), close the pipe."""
        os.write(self._w, b"x")
        if thread.is_alive():
            thread.join(join_s)
        for fd in (self.fd, self._w):
            try:
                os.close(fd)
            except OSError:
                pass
