"""The test harness's servers: their own ports, and up only when their own process answers."""

from __future__ import annotations

from pathlib import Path

import httpx
import pytest

from tests.support import ports
from tests.support.server import LiveServer


def test_ports_come_from_this_process_block_below_the_ephemeral_range() -> None:
    drawn = [ports.free_port() for _ in range(50)]
    block = ports._block()
    assert all(p in block for p in drawn)
    assert len(set(drawn)) == len(drawn)  # never twice within a block's worth of draws
    low = int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    assert block.stop <= low  # the kernel hands none of them to bind(0) or to a client
    assert block.start >= 20_000  # above Ray's worker ports (10002-19999)


@pytest.mark.slow
def test_a_server_whose_port_another_answers_on_starts_on_its_own(tmp_path: Path) -> None:
    """The CI failure of 318afbc: the port taken between the draw and the bind, the health
    check answered by the taker, and the test talking to another test's server."""
    server = LiveServer(tmp_path / "server")
    taken = server.port
    with ports.impostor(taken) as (_, seen):
        server.start()
        try:
            assert seen, "the impostor was never asked: the test shows nothing"
            assert server.port != taken
            assert server.proc is not None and ports.listens(server.proc.pid, server.port)
            assert httpx.get(f"{server.url}/api/health").json()["ok"] is True
            assert "cannot bind" in server.log()
        finally:
            server.stop()
