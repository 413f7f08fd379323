"""Typed dependency aliases shared by the routes (as in full-stack-fastapi-template)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Header, Request
from sqlalchemy.orm import Session

from backend.db import Database
from backend.events import Broadcaster
from backend.settings import Settings
from worker.contract.records import LEASE_HEADER


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_db(request: Request) -> Database:
    return request.app.state.db


def get_broadcaster(request: Request) -> Broadcaster:
    return request.app.state.broadcaster


def get_code_version(request: Request) -> str:
    return request.app.state.code_version


def get_instance(request: Request) -> str:
    """This server process's random id (its local workers' claims name it)."""
    return request.app.state.instance


def get_write_session(request: Request) -> Iterator[Session]:
    """A write session; its first statement takes SQLite's write lock (BEGIN IMMEDIATE).

    Use only where the route writes: the lock is held until the service
    function commits.
    """
    with get_db(request).write() as session:
        yield session


def get_read_session(request: Request) -> Iterator[Session]:
    """A read-only session on a WAL snapshot: never waits for writers."""
    with get_db(request).read() as session:
        yield session


SettingsDep = Annotated[Settings, Depends(get_settings)]
DatabaseDep = Annotated[Database, Depends(get_db)]
BroadcasterDep = Annotated[Broadcaster, Depends(get_broadcaster)]
CodeVersionDep = Annotated[str, Depends(get_code_version)]
SessionDep = Annotated[Session, Depends(get_write_session)]
ReadSessionDep = Annotated[Session, Depends(get_read_session)]
InstanceDep = Annotated[str, Depends(get_instance)]
#: The lease token a claim gave out; every later call on that run must carry it.
LeaseDep = Annotated[
    str | None,
    Header(
        alias=LEASE_HEADER,
        max_length=200,
        description="The lease token of the claim (the claim response's lease).",
    ),
]
