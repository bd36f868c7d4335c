"""The policy registry: the one place that builds, checks and describes policies by name.

Every command (``simulate``, ``compare``, ``sweep``, ``rl``, ``serve``, ``replay``) and the library
go through it, so a policy is written the same everywhere, ``name[:key=value[:key=value...]]``,
and a bad name or parameter is the same :class:`~safestop.errors.FieldError` whichever command
reads it: field ``policy`` (a command that takes the policy under another setting moves it there
with :meth:`~safestop.errors.FieldError.at`), the parameter in its path (``policy.params.gain``),
and a reason that names the policy and the parameter ("forward-headway: `gain` must be from 0
to 1, got 2").

A policy is registered once, with :func:`register_policy` (the built-in ones by
``safestop.policies``); a policy registered at run time is known to every command started in that
process.
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import Mapping
from typing import Any, TypeVar

from safestop.errors import FieldError
from safestop.policies.base import Policy
from safestop.policies.params import ParamInfo, check_params, describe_params

__all__ = [
    "POLICIES",
    "check_policy",
    "has_param",
    "make_policy",
    "parse_policy",
    "parse_value",
    "policy_class",
    "policy_parameters",
    "register_policy",
]

P = TypeVar("P", bound=type[Policy])

POLICIES: dict[str, type[Policy]] = {}
"""Every registered policy by name, in the order registered."""

_KEY = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def register_policy(cls: P) -> P:
    """Register a :class:`Policy` subclass under its own ``name`` (usable as a class decorator).

    The class must set ``name`` itself (it is what every summary records) and declare its
    parameters in ``Params`` (none: the base's empty one). Registering another class under a
    name already taken is an error; registering the same class again is nothing.
    """
    name = cls.__dict__.get("name")
    if not isinstance(name, str) or not name or name == Policy.name:
        raise TypeError(f"{cls.__qualname__} must set its own `name` to be registered")
    if not _NAME.match(name):
        raise TypeError(f"policy name {name!r} must be lowercase letters, digits and '-'")
    if POLICIES.get(name, cls) is not cls:
        raise TypeError(f"policy name {name!r} is already registered by {POLICIES[name].__qualname__}")
    describe_params(cls.Params)  # fails now, not at the first use, on a type a parameter cannot have
    POLICIES[name] = cls
    return cls


_NAME = re.compile(r"^[a-z][a-z0-9-]*$")


def policy_class(name: str) -> type[Policy]:
    """The registered class of ``name``; an unknown name is a :class:`FieldError` of field ``policy``."""
    cls = POLICIES.get(name)
    if cls is None:
        raise FieldError("policy", f": unknown policy {name!r}; known: {', '.join(sorted(POLICIES))}")
    return cls


def parse_value(text: str) -> object:
    """A parameter value as written on a command line: an integer, a real, true/false, or text."""
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    for kind in (int, float):
        with contextlib.suppress(ValueError):
            return kind(text)
    return text


def parse_policy(text: str) -> tuple[str, dict[str, object]]:
    """``name[:key=value...]`` as (name, parameters), each checked; a mistake is a :class:`FieldError`."""
    name, *pairs = (p.strip() for p in text.strip().split(":"))
    cls = policy_class(name)
    params: dict[str, object] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        key = key.strip()
        if not sep or not _KEY.match(key) or not value.strip():
            raise FieldError("policy", f"{name}: parameters are written key=value, got {pair!r}")
        if key in params:
            raise FieldError("policy", f"{name}: parameter {key!r} is given twice", path=f"policy.params.{key}")
        params[key] = parse_value(value.strip())
    check_params(name, cls.Params, params)
    return name, params


def check_policy(name: str, params: Mapping[str, Any] | None = None) -> None:
    """Check a policy's name and parameters against its declaration (no scenario needed)."""
    check_params(name, policy_class(name).Params, dict(params or {}))


def make_policy(name: str, **params: Any) -> Policy:
    """A fresh policy by name, or by ``name:key=value...``; a bad one is a :class:`FieldError` of field ``policy``.

    Keyword parameters join those written in ``name`` (the same parameter in both is an error).
    """
    base, written = parse_policy(name) if ":" in name else (name, {})
    twice = sorted(set(written) & set(params))
    if twice:
        raise FieldError("policy", f"{base}: parameter {twice[0]!r} is given twice", path=f"policy.params.{twice[0]}")
    return policy_class(base)(**written, **params)


def has_param(name: str, param: str) -> bool:
    """Whether the registered policy ``name`` declares ``param`` (False for an unknown policy)."""
    cls = POLICIES.get(name)
    return cls is not None and any(p.name == param for p in describe_params(cls.Params))


def policy_parameters(name: str) -> list[ParamInfo]:
    """The declared parameters of ``name``: type, default, bounds, help (``safestop policies``)."""
    return describe_params(policy_class(name).Params)
