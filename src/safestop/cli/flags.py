"""A library error's field, worded with the flag that sets it: the commands' one way of doing it."""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from contextlib import contextmanager

from safestop.errors import ConfigError, FieldError

__all__ = ["worded_with"]


@contextmanager
def worded_with(flags: Mapping[str, str]) -> Iterator[None]:
    """A :class:`FieldError` raised inside, as a :class:`ConfigError` naming its field's flag in ``flags``."""
    try:
        yield
    except FieldError as exc:
        raise ConfigError(exc.worded(flags)) from None
