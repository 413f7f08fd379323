"""The Rerun web viewer listens where its own setting says, never where the API does
(issue 21, item 6), and its gRPC ingest port never beyond loopback.

Each test starts the real ``rerun --serve-web`` of the installed rerun-sdk through the app
and reads the sockets its process listens on.
"""

from __future__ import annotations

import ipaddress
import os
import socket
from pathlib import Path

import psutil
import pytest
from fastapi import FastAPI

from backend import viewer as viewer_module
from backend.app import create_app
from tests.support import ports
from tests.support.app import settings_for


def _listening(pid: int) -> list[tuple[str, int]]:
    conns = psutil.Process(pid).net_connections(kind="inet")
    return [(c.laddr.ip, c.laddr.port) for c in conns if c.status == psutil.CONN_LISTEN]


def _start_viewer(app: FastAPI) -> tuple[int, list[tuple[str, int]]]:
    """Start the app's viewer, read where its process listens, stop it: (web port, sockets)."""
    viewer = app.state.viewer
    try:
        web = viewer.ensure()
        assert viewer.process is not None
        return web, _listening(viewer.process.pid)
    finally:
        viewer.stop()


def _loopback(ip: str) -> bool:
    return ipaddress.ip_address(ip).is_loopback


@pytest.mark.single_store
def test_the_viewer_stays_on_loopback_when_the_api_serves_every_interface(
    tmp_path: Path,
) -> None:
    app = create_app(settings_for(tmp_path, host="0.0.0.0", token="t"))
    web, listening = _start_viewer(app)
    assert ("127.0.0.1", web) in listening
    assert len(listening) == 2  # the web port and the gRPC ingest port
    assert all(_loopback(ip) for ip, _ in listening), listening


@pytest.mark.single_store
def test_its_own_setting_opens_the_web_port_only(tmp_path: Path) -> None:
    app = create_app(settings_for(tmp_path, viewer_host="0.0.0.0"))
    web, listening = _start_viewer(app)
    beyond = [(ip, port) for ip, port in listening if not _loopback(ip)]
    assert beyond == [("0.0.0.0", web)], listening


@pytest.mark.single_store
def test_a_web_port_another_process_answers_on_is_given_up_for_a_new_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The drawn web port taken before rerun binds it, by a server that answers 200: the viewer
    is started again on new ports, never handed out on the taker's."""
    with ports.impostor() as (taken, seen):
        draws = iter([taken])
        real = viewer_module._free_port
        monkeypatch.setattr(
            viewer_module, "_free_port", lambda host: next(draws, None) or real(host)
        )
        web, listening = _start_viewer(create_app(settings_for(tmp_path)))
    assert seen, "the taker was never asked: the test shows nothing"
    assert web != taken and ("127.0.0.1", web) in listening


@pytest.mark.single_store
def test_listens_reads_the_sockets_a_process_holds() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        assert not viewer_module._listens(os.getpid(), port)  # bound, not listening
        s.listen(1)
        assert viewer_module._listens(os.getpid(), port)
        assert not viewer_module._listens(os.getppid(), port)
