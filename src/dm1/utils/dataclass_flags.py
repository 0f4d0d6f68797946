"""Command-line flags generated from dataclass fields: a field's name, type, default and help are written
once, on the dataclass, and the parser is derived from them.

A field becomes ``--<name-with-dashes>`` (or ``metadata["flag"]``), with ``metadata["help"]`` as its help
and ``metadata["choices"]`` as its choices (``metadata["shown"]``: the default's text in the help, e.g.
``"the policy's"``); ``metadata["flag"] = None`` keeps a field off the command line. The value is parsed after the field's annotation:

=====================  ======================================================================
annotation             on the command line
=====================  ======================================================================
``int``, ``float``     ``--lr 3e-4``
``str``                ``--precision bf16``
``bool``               ``--layer-norm false`` (``true``/``false``, ``yes``/``no``, ``1``/``0``)
``X | None``           ``--grad-clip none`` or a value of ``X``
``tuple[X, ...]``      ``--nfe 1 2 5`` (one or more; ``--cameras`` with no value: empty)
``dict``               ``--options '{"jvp": "fused"}'`` (a JSON object)
=====================  ======================================================================

A flag that is not given leaves no attribute on the parsed namespace (``none`` is a value), so
:func:`given_fields` returns only what the command line changed; the help shows the value of the instance the parser was built for. Ranges are the
dataclass's own business (its ``__post_init__``), so a value is checked in one place.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import types
import typing
from collections.abc import Callable, Iterable, Mapping
from dataclasses import Field, fields

__all__ = ["add_field_flags", "apply_naming_the_flag", "flag_field", "flag_of", "given_fields"]

_TRUE, _FALSE = ("true", "yes", "1"), ("false", "no", "0")


def flag_field(default: object, help: str, **metadata) -> Field:
    """A dataclass field with its command-line ``help`` (and ``choices``, ``flag``) in its metadata."""
    return dataclasses.field(default=default, metadata={"help": help, **metadata})


def flag_of(field: Field) -> str | None:
    """The flag of ``field`` (``None``: not on the command line)."""
    return field.metadata.get("flag", "--" + field.name.replace("_", "-"))


def _boolean(text: str) -> bool:
    if text.lower() in _TRUE:
        return True
    if text.lower() in _FALSE:
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def _json_object(text: str) -> dict:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise argparse.ArgumentTypeError(f"not JSON ({err.msg}): {text!r}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object {{...}}, got {text!r}")
    return value


def _or_none(parse: Callable[[str], object]) -> Callable[[str], object]:
    def parse_or_none(text: str) -> object:
        return None if text.lower() == "none" else parse(text)

    parse_or_none.__name__ = getattr(parse, "__name__", "value")  # argparse names it in its errors
    return parse_or_none


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


_SCALARS: dict[type, Callable[[str], object]] = {int: _integer, float: _number, str: str, bool: _boolean}


def _parser_of(annotation: object) -> tuple[Callable[[str], object], str | None]:
    """(the type function, argparse ``nargs``) for a field annotation."""
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType) and type(None) in args:
        (inner,) = [a for a in args if a is not type(None)]
        parse, nargs = _parser_of(inner)
        return _or_none(parse), nargs
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
        return _SCALARS[args[0]], "*"
    if annotation is dict or origin is dict:
        return _json_object, None
    if annotation in _SCALARS:
        return _SCALARS[annotation], None
    raise TypeError(f"no command-line form for a field of type {annotation!r}")


def _shown(field: Field, value: object) -> str:
    """The default as the help shows it: ``metadata["shown"]``, or the value as it is written on the
    command line."""
    if "shown" in field.metadata:
        return field.metadata["shown"]
    if isinstance(value, tuple):
        return " ".join(map(str, value)) or "empty"
    if isinstance(value, dict):
        return json.dumps(value)
    return str(value).lower() if isinstance(value, bool) or value is None else str(value)


def _metavar(field: Field, parse: Callable[[str], object]) -> str | None:
    if field.metadata.get("choices") is not None:
        return None  # argparse lists the choices
    return "{true,false}" if getattr(parse, "__name__", "") == "_boolean" else field.name.upper()


def _flag_fields(instance: object, names: Iterable[str] | None) -> list[Field]:
    wanted = None if names is None else set(names)
    chosen = [f for f in fields(instance) if flag_of(f) and (wanted is None or f.name in wanted)]
    if wanted is not None and wanted - {f.name for f in chosen}:
        raise ValueError(
            f"{type(instance).__name__} has no command-line fields {sorted(wanted - {f.name for f in chosen})}"
        )
    return chosen


def add_field_flags(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    instance: object,
    names: Iterable[str] | None = None,
    default_text: str | None = None,
) -> None:
    """Add a flag for each command-line field of the dataclass ``instance`` (only ``names``, when
    given), showing the instance's value as the default (or ``default_text``, e.g. ``"each recipe's"``)."""
    hints = typing.get_type_hints(type(instance))
    for field in _flag_fields(instance, names):
        parse, nargs = _parser_of(hints[field.name])
        parser.add_argument(
            flag_of(field),
            dest=field.name,
            type=parse,
            nargs=nargs,
            default=argparse.SUPPRESS,  # absent unless given: ``none`` is a value
            choices=field.metadata.get("choices"),
            metavar=_metavar(field, parse),
            help=f"{field.metadata.get('help', '')} (default: {default_text or _shown(field, getattr(instance, field.name))})",
        )


def given_fields(args: argparse.Namespace, instance: object, names: Iterable[str] | None = None) -> dict:
    """The fields of ``instance`` that the command line ``args`` gave, by name (tuples as tuples)."""
    given = {}
    for field in _flag_fields(instance, names):
        if field.name in vars(args):
            value = getattr(args, field.name)
            given[field.name] = tuple(value) if isinstance(value, list) else value
    return given


def apply_naming_the_flag(
    build: Callable[..., object], given: dict, flags: Mapping[str, str | None]
) -> object:
    """``build(**given)``; its ``ValueError`` comes back led by the flag at fault (``flags``: field name
    -> flag): the first given field that fails on its own, its message without the field's name in
    front. An error that only the combination raises is left as it is."""
    try:
        return build(**given)
    except ValueError as err:
        for name, value in given.items():
            try:
                build(**{name: value})
            except ValueError as alone:
                text = str(alone)
                text = text[len(name) + 1 :] if text.startswith(f"{name} ") else text
                raise ValueError(f"{flags[name]}: {text}") from None
        raise err from None
