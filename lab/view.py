"""Where a session's Rerun view goes: a native viewer, the web viewer, an ``.rrd`` file.

:func:`open_view` turns a :class:`ViewRequest` into a :class:`View`: one
``rerun.RecordingStream`` with its outputs attached and a :class:`sinks.rerun_view.RerunSink`
logging into it. Used by ``wbv sweep``, ``wbv replay`` and ``wbv view`` alike.

- ``rrd``: the stream is saved to that file (``rerun.FileSink``), as fast as it is logged.
- ``viewer``: the native viewer, started **only where a display exists** (``DISPLAY`` naming an
  X server whose socket is there, or a Wayland socket; macOS and Windows always have one).
  Without one: one line saying so, and the run goes on (rerun's own ``spawn`` would wait 11 s,
  then drop all data). The viewer is the bundled ``rerun`` binary, bound to 127.0.0.1, in its own
  session: it stays open after the run, for looking.
- ``web``: the bundled ``rerun --serve-web --bind 127.0.0.1`` (the SDK's own ``serve_grpc`` /
  ``serve_web_viewer`` listen on 0.0.0.0, every interface, so they are not used); the URL is
  printed. The server is stopped with the view (:meth:`View.close`), a web page already open
  keeps what it received.

Rerun's usage analytics are switched off for the processes started here (``RERUN_ANALYTICS=0``):
nothing leaves the machine.
"""
from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
import urllib.parse
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Callable, TextIO

from lab.processes import stop_process_group
if TYPE_CHECKING:
    from sinks.rerun_view import RerunSink

try:                                    # the viewer binary shipped with rerun-sdk
    import rerun_cli
except ImportError:                     # pragma: no cover - then `rerun` on PATH
    rerun_cli = None

LOOPBACK = "127.0.0.1"
APPLICATION_ID = "wbvlab"


class ViewInputError(ValueError):
    """A mistake in a view option (one line; exit status 2)."""

    user_error = True


@dataclass
class ViewRequest:
    """What was asked. ``auto``: the native viewer where a display exists, else nothing (with a
    one-line note) - the default of ``wbv sweep``."""

    viewer: bool = False
    web: bool = False
    rrd: Path | None = None
    auto: bool = False
    web_port: int | None = None          # None: a free port
    grpc_port: int | None = None

    @property
    def anything(self) -> bool:
        return self.viewer or self.web or self.rrd is not None or self.auto

    def check(self) -> None:
        """User errors before anything starts (``--rrd`` into a missing folder, ...)."""
        if self.rrd is not None:
            p = Path(self.rrd)
            if p.suffix != ".rrd":
                raise ViewInputError(f"--rrd: {p}: the file name must end in .rrd")
            if p.is_dir():
                raise ViewInputError(f"--rrd: {p} is a folder")
            if not p.parent.is_dir():
                raise ViewInputError(f"--rrd: folder {p.parent} does not exist")
        for name, port in (("web port", self.web_port), ("gRPC port", self.grpc_port)):
            if port is not None and not 0 < port < 65536:
                raise ViewInputError(f"--port: {name} {port} is not a TCP port (1-65535)")


def sweep_request(no_view: bool, viewer: bool = False, web: bool = False,
                  rrd: Path | None = None) -> ViewRequest:
    """What ``wbv sweep`` shows: ``--no-view`` nothing; else what was asked, or by default the
    native viewer where a display exists (``auto``)."""
    if no_view:
        if viewer or web or rrd is not None:
            raise ViewInputError("--no-view: cannot be combined with --view, --web or --rrd")
        return ViewRequest()
    return ViewRequest(viewer=viewer, web=web, rrd=rrd,
                       auto=not (viewer or web or rrd is not None))


def has_display(env: dict | None = None) -> bool:
    """True where a native window can open (never guess yes on a headless Linux)."""
    env = os.environ if env is None else env
    if sys.platform in ("darwin", "win32"):
        return True
    wayland = env.get("WAYLAND_DISPLAY")
    if wayland:
        sock = Path(wayland) if os.path.isabs(wayland) else \
            Path(env.get("XDG_RUNTIME_DIR", "/run/user/%d" % os.getuid())) / wayland
        if sock.exists():
            return True
    display = env.get("DISPLAY", "")
    if not display:
        return False
    if display.startswith(":"):                  # local X server: its socket must be there
        number = display[1:].split(".")[0]
        return number.isdigit() and Path(f"/tmp/.X11-unix/X{number}").exists()
    return True                                   # host:N (e.g. ssh -X forwarding)


def rerun_executable() -> str:
    """The rerun binary bundled with rerun-sdk (not the console-script wrapper: killing a
    wrapper can leave the binary running)."""
    if rerun_cli is not None:
        exe = Path(rerun_cli.__file__).parent / ("rerun.exe" if os.name == "nt" else "rerun")
        if exe.exists():
            return str(exe)
    return "rerun"


def free_port() -> int:
    with socket.socket() as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


def _wait_listening(port: int, proc: subprocess.Popen, timeout_s: float = 15.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        with socket.socket() as s:
            s.settimeout(0.2)
            if s.connect_ex((LOOPBACK, port)) == 0:
                return True
        time.sleep(0.05)
    return False


def _child_env() -> dict:
    env = dict(os.environ)
    env["RERUN_ANALYTICS"] = "0"
    return env


@dataclass
class View:
    """An open view: ``sink`` goes into the session's sinks; :meth:`close` after the session."""

    stream: object | None
    sink: RerunSink | None
    url: str | None = None                         # the web viewer's address
    notes: list[str] = field(default_factory=list)
    _server: subprocess.Popen | None = None
    _closed: bool = False

    def wait_served(self, out: TextIO) -> None:
        """Keep the web viewer up until Ctrl-C / SIGTERM (``wbv replay --web``)."""
        if self._server is None:
            return
        print(f"web viewer: {self.url} (serving; Ctrl-C to stop)", file=out, flush=True)
        try:
            while self._server.poll() is None:
                time.sleep(0.2)
        except KeyboardInterrupt:
            pass

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self.sink is not None:
            self.sink.close()
        if self.stream is not None:
            try:
                self.stream.flush(timeout_sec=5.0)
            except TypeError:                       # older SDKs: no timeout argument
                self.stream.flush()
            except Exception:  # noqa: BLE001 - closing a view never fails a run
                pass
            try:
                self.stream.disconnect()
            except Exception:  # noqa: BLE001
                pass
        if self._server is not None:
            stop_process_group(self._server)


def open_view(req: ViewRequest, *, out: TextIO | None = None,
              on_error: Callable[[str], None] | None = None, strict: bool = False,
              recording_id: str | None = None, env: dict | None = None,
              batch_samples: int | None = None) -> View:
    """Start what ``req`` asks; notes (no display, the URL) are printed to ``out`` as single
    lines. Returns a View whose ``sink`` is None when nothing is to be shown."""
    out = out or sys.stderr
    req.check()
    notes: list[str] = []
    viewer = req.viewer or req.auto
    if viewer and not has_display(env):
        notes.append("wbv: note: no display here (DISPLAY/WAYLAND_DISPLAY), so no native viewer"
                     + ("; use --web or --rrd FILE to look at the sweep" if req.auto else
                        "; the run goes on (use --web or --rrd FILE)"))
        viewer = False
    if not (viewer or req.web or req.rrd is not None):
        for n in notes:
            print(n, file=out, flush=True)
        return View(None, None, notes=notes)
    # imported only when there is something to show: importing rerun costs wbv ~0.4 s
    from sinks.rerun_view import RerunSink, blueprint, rr
    if rr is None:
        notes.append("wbv: warning: rerun-sdk is not importable; no view (pip install -e .)")
        for n in notes:
            print(n, file=out, flush=True)
        return View(None, None, notes=notes)
    sinks = []
    server = None
    url = None
    if req.rrd is not None:
        sinks.append(rr.FileSink(str(req.rrd)))
    if req.web:
        grpc_port = req.grpc_port or free_port()
        web_port = req.web_port or free_port()
        server = subprocess.Popen(
            [rerun_executable(), "--serve-web", "--bind", LOOPBACK, "--port", str(grpc_port),
             "--web-viewer-port", str(web_port)],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            start_new_session=True, env=_child_env())
        if not (_wait_listening(grpc_port, server) and _wait_listening(web_port, server)):
            stop_process_group(server)
            server = None
            notes.append("wbv: warning: the web viewer did not start (ports "
                         f"{grpc_port}/{web_port} on {LOOPBACK}); the run goes on")
        else:
            proxy = f"rerun+http://{LOOPBACK}:{grpc_port}/proxy"
            sinks.append(rr.GrpcSink(proxy))
            url = f"http://{LOOPBACK}:{web_port}/?url={urllib.parse.quote(proxy, safe='')}"
            notes.append(f"wbv: web viewer: {url}")
    if viewer:
        port = free_port()
        proc = subprocess.Popen([rerun_executable(), "--bind", LOOPBACK, "--port", str(port)],
                                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL, start_new_session=True,
                                env=_child_env())
        if _wait_listening(port, proc):
            sinks.append(rr.GrpcSink(f"rerun+http://{LOOPBACK}:{port}/proxy"))
            notes.append(f"wbv: native viewer started (pid {proc.pid})")
        else:
            stop_process_group(proc)
            notes.append("wbv: warning: the native viewer did not start; the run goes on")
    for n in notes:
        print(n, file=out, flush=True)
    if not sinks:
        return View(None, None, notes=notes, _server=server)
    try:
        stream = rr.RecordingStream(APPLICATION_ID,
                                    recording_id=recording_id or str(uuid.uuid4()))
        stream.set_sinks(*sinks, default_blueprint=blueprint())
    except Exception as exc:  # noqa: BLE001 - a view that cannot start never stops a run
        print(f"wbv: warning: the view could not start ({type(exc).__name__}: {exc}); the run goes on",
              file=out, flush=True)
        if server is not None:
            stop_process_group(server)
        return View(None, None, notes=notes)
    sink = RerunSink(stream, on_error=on_error, strict=strict, send_blueprint=False,
                     batch_samples=batch_samples)
    return View(stream, sink, url=url, notes=notes, _server=server)
