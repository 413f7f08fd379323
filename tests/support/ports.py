"""Ports for the servers that tests start, and whether a given process is the one listening.

A port probed free with ``bind(("127.0.0.1", 0))`` is a port of the kernel's ephemeral range:
until the server binds it, another test process may be handed the same one, or an outgoing
connection may take it as its local port. Then one server fails to bind while the other answers
its health checks, and a test talks to another test's server (seen in CI: a run claimed by a
foreign worker, "Connection refused" when the other test ended). So each pytest-xdist process
draws from its own block of ports below the ephemeral range (and above Ray's worker ports,
10002-19999), in turn, and a server is known to be up only once *its* process listens.
"""

from __future__ import annotations

import itertools
import os
import random
import socket
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import psutil

#: Blocks of ports, one per pytest-xdist process (``gw0``, ``gw1``, ...; wrapping after six).
FIRST_PORT = 20_000
BLOCK = 2_000
BLOCKS = 6


def _block() -> range:
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")  # "" outside xdist
    index = int(worker[2:]) if worker.startswith("gw") and worker[2:].isdigit() else 0
    start = FIRST_PORT + (index % BLOCKS) * BLOCK
    return range(start, start + BLOCK)


_block_ports = _block()
# A random starting point, so that two test sessions of one machine rarely walk in step.
_turn = itertools.islice(itertools.cycle(_block_ports), random.randrange(len(_block_ports)), None)


def free_port() -> int:
    """A port of this process's block that nothing is bound to now, never the same twice in a
    row of ``BLOCK`` draws (so two servers of one test never share one before binding)."""
    for _ in range(len(_block_ports)):
        port = next(_turn)
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    raise RuntimeError(f"no free port in {_block_ports}")


def listens(pid: int, port: int) -> bool:
    """Whether process ``pid`` or one of its children listens on TCP ``port``."""
    try:
        root = psutil.Process(pid)
        procs = [root, *root.children(recursive=True)]
    except psutil.NoSuchProcess:
        return False
    for proc in procs:
        try:
            conns = proc.net_connections(kind="tcp")
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
        if any(c.status == psutil.CONN_LISTEN and c.laddr.port == port for c in conns):
            return True
    return False


@contextmanager
def impostor(port: int = 0) -> Iterator[tuple[int, list[str]]]:
    """Another server on ``port`` (0: one the kernel picks) that answers every GET with 200, as a
    health check or a viewer page would: ``(its port, the paths it was asked for)``."""
    seen: list[str] = []

    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            seen.append(self.path)
            self.send_response(200)
            self.send_header("Content-Length", "2")
            self.end_headers()
            self.wfile.write(b"{}")

        def log_message(self, *args: object) -> None:
            pass

    httpd = ThreadingHTTPServer(("127.0.0.1", port), Handler)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    try:
        yield httpd.server_address[1], seen
    finally:
        httpd.shutdown()
        httpd.server_close()
