"""Typed dependency aliases shared by the routes (as in full-stack-fastapi-template).

The ones that only look up app state are ``async``: FastAPI runs a plain ``def`` dependency
in a worker thread, and under load that thread hop waits behind every other thread call.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Header, Request
from sqlalchemy.orm import Session

from backend.db import Database
from backend.errors import Invalid
from backend.events import Broadcaster
from backend.settings import Settings
from backend.storage.common import LeaseHolder
from worker.contract.compat import MAX_VOCABULARY_CHARS, Vocabulary, parse_vocabulary
from worker.contract.fields import Int64
from worker.contract.protocol import CONFIG_VOCABULARY_HEADER
from worker.contract.records import LEASE_HEADER


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_db(request: Request) -> Database:
    return request.app.state.db


async def get_broadcaster(request: Request) -> Broadcaster:
    return request.app.state.broadcaster


async def get_code_version(request: Request) -> str:
    return request.app.state.code_version


async def get_instance(request: Request) -> str:
    """This server process's random id (its local workers' claims name it)."""
    return request.app.state.instance


def get_write_session(request: Request) -> Iterator[Session]:
    """A write session; its first statement takes SQLite's write lock (BEGIN IMMEDIATE).

    Use only where the route writes: the lock is held until the service
    function commits.
    """
    with request.app.state.db.write() as session:
        yield session


def get_read_session(request: Request) -> Iterator[Session]:
    """A read-only session on a WAL snapshot: never waits for writers.

    Only for a sync route that returns a ``Response`` itself: with a response model FastAPI
    validates in another thread call while this session still holds its connection, and
    under load every thread then waits for a connection that waits for a thread (issue 21).
    Reads the dashboard polls go through ``api.reads.LightReads`` instead.
    """
    with request.app.state.db.read() as session:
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


async def get_vocabulary(
    header: Annotated[
        str | None,
        Header(
            alias=CONFIG_VOCABULARY_HEADER,
            max_length=MAX_VOCABULARY_CHARS,
            description="The claiming worker's config vocabulary (JSON: field -> values of a "
            "Literal field, or null): only runs it can read are handed to it.",
        ),
    ] = None,
) -> Vocabulary | None:
    """The claim's vocabulary header, parsed; a bad one is a 422 that names the header."""
    if header is None:
        return None
    try:
        return parse_vocabulary(header)
    except ValueError as exc:
        raise Invalid.at(["header", CONFIG_VOCABULARY_HEADER], str(exc)) from None


#: What a claiming worker reads (None: a worker that does not say, so any run).
VocabularyDep = Annotated[Vocabulary | None, Depends(get_vocabulary)]


async def get_holder(run_id: Int64, lease: LeaseDep = None) -> LeaseHolder:
    """The caller of a claimed run's call: the path's run and the lease header (the worker
    name, where the call gives one, comes from its body or query: ``LeaseHolder.named``)."""
    return LeaseHolder(run_id=run_id, lease=lease)


HolderDep = Annotated[LeaseHolder, Depends(get_holder)]
