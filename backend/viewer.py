"""The Rerun web viewer of the installed rerun-sdk, started on first use.

The viewer's page and WebAssembly are built into the ``rerun`` binary, so the
server runs ``rerun --serve-web`` once, without a file (with a file it would spin a
core streaming it; without one it idles and loads each run's recording from the API
by ``?url=``), and stops it with itself.

It listens on ``viewer_host`` (``UGARL_VIEWER_HOST``, default 127.0.0.1), not on the API's
address: the viewer has no authentication, so serving the API on every interface does not
put the viewer there too. Its gRPC ingest server (logging SDKs push data into it) never
listens beyond loopback: on a loopback viewer host it binds there; on any other, the viewer
is given a URI to show instead, which makes ``rerun --serve-web`` start no gRPC server at all.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path

import httpx

from backend.settings import is_loopback

STARTUP_SECONDS = 20.0


#: Starts of the viewer process before giving up, each on newly drawn ports.
STARTS = 3


class ViewerError(RuntimeError):
    """The viewer could not be started."""


class PortTaken(ViewerError):
    """The viewer's process exited while starting: its ports may have been taken meanwhile."""


def _free_port(host: str) -> int:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def _listens(pid: int, port: int) -> bool:
    """Whether process ``pid`` holds a listening TCP socket on ``port``: a web server that
    answers on a port drawn free may be another process that took it first. Read from Linux's
    ``/proc``; assumed elsewhere, where there is no portable way to tell."""
    fds = Path(f"/proc/{pid}/fd")
    if not fds.is_dir():
        return True
    listening = set()
    for table in ("tcp", "tcp6"):
        with contextlib.suppress(OSError):
            for line in Path(f"/proc/net/{table}").read_text().splitlines()[1:]:
                fields = line.split()  # local address, ..., state (0A: LISTEN), ..., inode
                if fields[3] == "0A" and int(fields[1].rsplit(":", 1)[1], 16) == port:
                    listening.add(fields[9])
    owned = set()
    for fd in fds.iterdir():
        with contextlib.suppress(OSError):
            target = os.readlink(fd)
            if target.startswith("socket:["):
                owned.add(target[len("socket:[") : -1])
    return bool(listening & owned)


def _die_with_parent() -> None:
    """SIGKILL the viewer if the server dies without stopping it (kill -9)."""
    with contextlib.suppress(OSError, AttributeError):
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def rerun_binary() -> Path:
    import rerun_cli

    return Path(rerun_cli.__file__).with_name("rerun")


class RerunViewer:
    """One ``rerun --serve-web`` process per server; thread-safe."""

    def __init__(self, bind: str = "127.0.0.1") -> None:
        self.bind = bind
        self.process: subprocess.Popen[bytes] | None = None
        self.port: int | None = None
        self._lock = threading.Lock()

    def ensure(self) -> int:
        """Start the viewer if it is not running; return its HTTP port."""
        with self._lock:
            if self.process is not None and self.process.poll() is None and self.port:
                return self.port
            self.port = self._start()
            return self.port

    def _start(self) -> int:
        """Start the viewer on ports drawn free; again on new ones if they were taken meanwhile
        (the process exits, or another process answers on the web port)."""
        for _attempt in range(STARTS - 1):
            with contextlib.suppress(PortTaken):
                return self._launch()
        return self._launch()

    def _launch(self) -> int:
        connect = "127.0.0.1" if self.bind in ("0.0.0.0", "::") else self.bind
        web = _free_port(self.bind)
        cmd = [
            str(rerun_binary()),
            "--serve-web",
            "--bind",
            self.bind,
            "--web-viewer-port",
            str(web),
        ]
        if is_loopback(self.bind):
            cmd += ["--port", str(_free_port(self.bind))]
        else:
            # A URI to show means no gRPC server; a browser elsewhere finds nothing at its own
            # loopback address, and every link the API gives names its recording (?url=).
            cmd.append(f"rerun+http://127.0.0.1:{_free_port('127.0.0.1')}/proxy")
        env = {**os.environ, "RERUN_ANALYTICS": "0"}
        self.process = subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=env,
            preexec_fn=_die_with_parent,
        )
        host = f"[{connect}]" if ":" in connect else connect
        deadline = time.monotonic() + STARTUP_SECONDS
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise PortTaken(f"rerun --serve-web exited with {self.process.returncode}")
            with contextlib.suppress(httpx.HTTPError):
                answer = httpx.get(f"http://{host}:{web}/", timeout=1.0).status_code == 200
                if answer and _listens(self.process.pid, web):
                    return web
            time.sleep(0.1)
        self.stop()
        raise ViewerError(f"rerun --serve-web did not answer on port {web} in {STARTUP_SECONDS} s")

    def stop(self) -> None:
        with self._lock:
            proc, self.process, self.port = self.process, None, None
        if proc is not None and proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
