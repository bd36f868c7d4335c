"""A policy's parameters, declared once: name, type, default, bounds and a one-line help.

A policy declares its parameters as a frozen dataclass named ``Params`` on its class, one line a
parameter, with :func:`param` giving the default, the help and the bounds; the annotation is the
type::

    class MyPolicy(Policy):
        name = "my-policy"

        @dataclass(frozen=True)
        class Params(PolicyParams):
            gain: float = param(0.5, "share of the error the policy corrects", low=0.0, high=1.0)

        params: Params

:func:`check_params` validates values against the declaration (the one check of every command
and the library), :func:`describe_params` says what is declared (``safestop policies``). The
types a parameter may have: ``float``, ``int``, ``bool``, ``str``, a ``Literal`` of texts,
``tuple[int, ...]`` and unions of these with ``None``.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal, TypeVar, get_args, get_origin

from safestop.errors import FieldError

__all__ = ["NoParams", "ParamInfo", "PolicyParams", "check_params", "describe_params", "param", "policy_error"]

T = TypeVar("T")
_KEY = "safestop"


@dataclass(frozen=True)
class _Spec:
    help: str
    low: float | None
    high: float | None
    low_open: bool
    high_open: bool
    unit: str
    kind: str | None


def param(default: T, doc: str, *, low: float | None = None, high: float | None = None,
          low_open: bool = False, high_open: bool = False, unit: str = "", kind: str | None = None) -> T:
    """Declare one parameter of a ``Params`` dataclass: its default, one-line help (``doc``) and bounds.

    ``low`` / ``high`` bound a number (``low_open``: strictly above); ``unit`` follows the bounds
    in messages (``from 1 to 600 s``); ``kind`` words the values it takes when the type alone
    does not say it ("'all' or stop numbers joined by '+'").
    """
    spec = _Spec(doc, low, high, low_open, high_open, unit, kind)
    return dataclasses.field(default=default, metadata={_KEY: spec})


@dataclass(frozen=True)
class PolicyParams:
    """The parameters of a policy that has none; every ``Params`` derives from it."""


NoParams = PolicyParams


@dataclass(frozen=True)
class ParamInfo:
    """What a parameter is, for ``safestop policies`` and the documentation."""

    name: str
    type: str
    default: object
    bounds: str
    help: str


def policy_error(policy: str, reason: str, param: str | None = None) -> FieldError:
    """The error of a policy's setting: on the policy, or on its parameter ``param`` (the path says which).

    The reason is the sentence every command gives: "forward-headway: `gain` must be ...".
    """
    if param is None:
        return FieldError("policy", f"{policy}: {reason}", path="policy")
    return FieldError("policy", f"{policy}: `{param}` {reason}", path=f"policy.params.{param}")


def _hints(cls: type[PolicyParams]) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _members(hint: Any) -> tuple[Any, ...]:
    if get_origin(hint) in (typing.Union, types.UnionType):
        return get_args(hint)
    return (hint,)


def _convert(value: object, hint: Any) -> tuple[bool, object]:
    """(accepted, value as the type holds it) of ``value`` against one member of a type."""
    origin = get_origin(hint)
    if hint is type(None):
        return value is None, value
    if origin is Literal:
        return any(value == a and type(value) is type(a) for a in get_args(hint)), value
    if origin is tuple:
        if isinstance(value, list | tuple) and all(isinstance(v, int) and not isinstance(v, bool) for v in value):
            return True, tuple(value)
        return False, value
    if hint is bool:
        return isinstance(value, bool), value
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool), value
    if hint is float:
        if isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value):
            return True, float(value)
        return False, value
    if hint is str:
        return isinstance(value, str), value
    raise TypeError(f"a policy parameter cannot be of type {hint!r}")


def _number_bounds(spec: _Spec) -> str:
    unit = f" {spec.unit}" if spec.unit else ""
    low, high = spec.low, spec.high
    if low is not None and high is not None and not (spec.low_open or spec.high_open):
        return f"from {low:g} to {high:g}{unit}"
    parts = []
    if low is not None:
        parts.append(f"above {low:g}{unit}" if spec.low_open else f"at least {low:g}{unit}")
    if high is not None:
        parts.append(f"below {high:g}{unit}" if spec.high_open else f"at most {high:g}{unit}")
    return " and ".join(parts)


def _type_words(hint: Any, spec: _Spec) -> str:
    """The values a parameter takes, in words ("a number from 0 to 1", "'arrival' or 'ready'")."""
    if spec.kind is not None:
        return spec.kind
    words: list[str] = []
    bounds = _number_bounds(spec)
    for member in _members(hint):
        if member is type(None):
            continue
        if get_origin(member) is Literal:
            words.extend(repr(a) for a in get_args(member))
        elif get_origin(member) is tuple:
            words.append("a list of integers")
        elif member is bool:
            words.append("true or false")
        elif member is int:
            words.append("an integer" + (f" {bounds}" if bounds else ""))
        elif member is float:
            words.append("a number" + (f" {bounds}" if bounds else ""))
        elif member is str:
            words.append("text")
    return words[0] if len(words) == 1 else ", ".join(words[:-1]) + " or " + words[-1]


def _type_text(hint: Any) -> str:
    """A short type for the table of ``safestop policies``."""
    names = []
    for member in _members(hint):
        if member is type(None):
            names.append("none")
        elif get_origin(member) is Literal:
            names.extend(repr(a) for a in get_args(member))
        elif get_origin(member) is tuple:
            names.append("list of integers")
        else:
            names.append({bool: "true/false", int: "integer", float: "number", str: "text"}.get(member, str(member)))
    return " | ".join(names)


def _spec(f: dataclasses.Field[Any]) -> _Spec:
    spec = f.metadata.get(_KEY)
    if spec is None:
        return _Spec("", None, None, False, False, "", None)
    assert isinstance(spec, _Spec)
    return spec


def _check_one(policy: str, name: str, value: object, hint: Any, spec: _Spec) -> object:
    for member in _members(hint):
        ok, held = _convert(value, member)
        if ok:
            break
    else:
        raise policy_error(policy, f"must be {_type_words(hint, spec)}, got {value!r}", name)
    if isinstance(held, float | int) and not isinstance(held, bool):
        x = float(held)
        low, high = spec.low, spec.high
        if (low is not None and (x < low or (spec.low_open and x == low))) or (
                high is not None and (x > high or (spec.high_open and x == high))):
            others = [repr(a) for m in _members(hint) if get_origin(m) is Literal for a in get_args(m)]
            alt = f" or {' or '.join(others)}" if others else ""
            raise policy_error(policy, f"must be {_number_bounds(spec)}{alt}, got {held:g}", name)
    return held


def check_params(policy: str, cls: type[PolicyParams], values: Mapping[str, object]) -> PolicyParams:
    """``cls`` made of ``values`` (the others at their defaults), each checked against its declaration.

    A name that is no parameter, a value of the wrong type or out of its bounds is a
    :class:`~safestop.errors.FieldError` of field ``policy`` (its path names the parameter).
    """
    declared = {f.name: f for f in dataclasses.fields(cls)}
    for key in values:
        if key not in declared:
            known = ", ".join(declared) or "none"
            raise FieldError("policy", f"{policy}: unknown parameter {key!r}; known: {known}",
                             path=f"policy.params.{key}")
    hints = _hints(cls)
    checked = {key: _check_one(policy, key, value, hints[key], _spec(declared[key])) for key, value in values.items()}
    return cls(**checked)


def describe_params(cls: type[PolicyParams]) -> list[ParamInfo]:
    """Each declared parameter: name, type, default, bounds and help, in declaration order."""
    hints = _hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        spec = _spec(f)
        bounds = _number_bounds(spec)
        out.append(ParamInfo(f.name, _type_text(hints[f.name]), f.default, bounds, spec.help))
    return out
