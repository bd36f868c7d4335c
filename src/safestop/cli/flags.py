"""A library error's field, worded with the flag that sets it: the commands' one way of doing it."""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from contextlib import contextmanager

from safestop.errors import ConfigError, SafestopError

__all__ = ["worded_with"]


@contextmanager
def worded_with(flags: Mapping[str, str]) -> Iterator[None]:
    """An error raised inside that names a setting, as a :class:`ConfigError` naming its flag in ``flags``.

    A setting is named as the error's field or in its mentions (a GTFS import's ``{zone_half_width_m}``);
    an error that names none is raised as it is.
    """
    try:
        yield
    except SafestopError as exc:
        if exc.field is None and not exc.mentions:
            raise
        raise ConfigError(exc.worded(flags)) from None
