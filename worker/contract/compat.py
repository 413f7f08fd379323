"""Which stored runs a worker of another code version can train: its config vocabulary.

A lab's workers need not all run the server's code (a study pins its learning code while the
project moves on). A worker whose ``TrainConfig`` lacks a field, or a value of a ``Literal``
field, cannot read a config that uses it (``extra="forbid"``), so it would fail the run. So a
worker says at its claim what it reads (``vocabulary``, in ``protocol.CONFIG_VOCABULARY_HEADER``)
and the server hands it only runs it can read (``unreadable``), with the fields it does not know
left out of the config (``readable_config``).

A field the worker does not know may still be at its default: fields are added with the default
that keeps the old behaviour, so leaving it out gives the worker the run it would have trained.
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import cache
from typing import Annotated, Any, Literal, get_args, get_origin

from annotated_types import Len
from pydantic import BaseModel, StringConstraints, TypeAdapter, ValidationError

from worker.contract.config import TrainConfig

#: The limits of a vocabulary the server reads: fields, values per field, characters of JSON.
MAX_VOCABULARY_FIELDS = 500
MAX_FIELD_VALUES = 100
MAX_VOCABULARY_CHARS = 16_000

#: Field -> the values a Literal field may take (None: any value its type allows).
Vocabulary = dict[str, list[str] | None]

_FieldName = Annotated[str, StringConstraints(pattern=r"^[a-z][a-z0-9_]{0,63}$")]
_Value = Annotated[str, StringConstraints(max_length=200)]
_WIRE: TypeAdapter[Vocabulary] = TypeAdapter(
    Annotated[
        dict[_FieldName, Annotated[list[_Value], Len(0, MAX_FIELD_VALUES)] | None],
        Len(0, MAX_VOCABULARY_FIELDS),
    ]
)


def vocabulary(model: type[BaseModel] = TrainConfig) -> Vocabulary:
    """What a worker of this code reads: every field of ``model``, with a Literal's values."""
    out: Vocabulary = {}
    for name, info in model.model_fields.items():
        ann = info.annotation
        out[name] = [str(v) for v in get_args(ann)] if get_origin(ann) is Literal else None
    return out


def parse_vocabulary(text: str) -> Vocabulary:
    """A vocabulary header's JSON, validated; the ``ValueError`` says where and what is wrong."""
    if len(text) > MAX_VOCABULARY_CHARS:
        raise ValueError(f"longer than {MAX_VOCABULARY_CHARS} characters")
    try:
        return _WIRE.validate_json(text)
    except ValidationError as exc:
        first = exc.errors(include_url=False)[0]
        where = ".".join(str(p) for p in first["loc"])
        raise ValueError(f"{where}: {first['msg']}" if where else first["msg"]) from None


@cache
def _defaults() -> dict[str, Any]:
    return TrainConfig().model_dump(mode="json")


def unreadable(config: Mapping[str, Any], vocab: Vocabulary) -> list[str]:
    """The settings of a stored ``config`` (JSON) that a worker reading ``vocab`` cannot train:
    a field it does not know away from this code's default, or a value it does not know."""
    defaults = _defaults()
    out = []
    for name, value in config.items():
        if name not in vocab:
            if name not in defaults or value != defaults[name]:
                out.append(f"{name}={value!r}")
            continue
        values = vocab[name]
        if values is not None and str(value) not in values:
            out.append(f"{name}={value!r}")
    return out


def readable_config(config: Mapping[str, Any], vocab: Vocabulary) -> dict[str, Any]:
    """``config`` as that worker reads it: the fields it does not know (at their defaults, see
    :func:`unreadable`) left out, so it takes its own default, the same behaviour."""
    return {k: v for k, v in config.items() if k in vocab}
