"""Exceptions raised by safestop.

Every error a user can cause derives from :class:`SafestopError`; the command line turns any of
them into one line on standard error and exit status 2.

An error about one setting carries that setting's name in :attr:`SafestopError.field` (the
library's name: ``duration_s``, ``seed``, ``out``, ``policy``) and the rest of the sentence in
:attr:`SafestopError.reason`; an error in a scenario or sweep file carries the dotted path of the
field in :attr:`SafestopError.path` (``route.stops[2].position_m``; the message names it too).
The library words an error with the field (``` `duration_s` must be ...```); only the command
line knows which flag sets a field and words the same error with the flag (``--duration must be
...``), see :meth:`SafestopError.worded`. A reason that speaks of another setting names it as
``{overwrite}`` and lists it in ``mentions``; the library words it `` `overwrite` ``, the command
line as its flag. No error is ever routed by its text: the field and the path are data. A note or
a warning that speaks of a setting is a :class:`Remark`, worded the same way.
"""

from __future__ import annotations

from collections.abc import Mapping

__all__ = [
    "ConfigError",
    "FieldError",
    "InfeasibleActionError",
    "PathValueError",
    "Remark",
    "SafestopError",
    "ScenarioError",
    "worded",
]


class SafestopError(Exception):
    """Base class of every error safestop raises on purpose.

    ``SafestopError("reason")`` is a whole sentence; ``SafestopError("must be ...", field="seed")``
    is about one setting and reads "`seed` must be ...".
    """

    def __init__(self, reason: str, *, field: str | None = None, path: str | None = None,
                 mentions: tuple[str, ...] = ()) -> None:
        self.reason = reason
        self.field = field
        # where in a file or a setting the error is (``route.stops[2].position_m``, ``policy.params.gain``)
        self.path = path if path is not None else field
        # other settings the reason speaks of, written ``{name}`` in it
        self.mentions = tuple(mentions)
        super().__init__(self.worded())

    def worded(self, names: Mapping[str, str] | None = None) -> str:
        """The message, each setting named as ``names`` calls it (a flag), or in backquotes."""
        return self.remark().worded(names)

    def remark(self) -> Remark:
        """The message as a :class:`Remark`: its settings still data, for a table cell or a note to word later."""
        if self.field is None:
            return Remark(self.reason, self.mentions)
        sep = "" if self.reason[:1] in (":", ",") else " "
        return Remark(f"{{{self.field}}}{sep}{self.reason}", (self.field, *self.mentions))

    def __str__(self) -> str:
        return self.worded()

    def __reduce__(self) -> tuple[object, ...]:
        # Errors raised in worker processes cross back pickled; keep the field.
        return (_rebuild, (type(self), self.reason, self.field, self.path, self.mentions))


def _rebuild(cls: type[SafestopError], reason: str, field: str | None, path: str | None,
             mentions: tuple[str, ...] = ()) -> SafestopError:
    return cls(reason, field=field, path=path, mentions=mentions)


def _mention(text: str, mentions: tuple[str, ...], names: Mapping[str, str]) -> str:
    """``text`` with each ``{name}`` of ``mentions`` worded as ``names`` calls it, or in backquotes."""
    for other in mentions:
        text = text.replace(f"{{{other}}}", names.get(other, f"`{other}`"))
    return text


class Remark(str):
    """A note or a warning that speaks of settings, worded as an error is (:meth:`SafestopError.worded`).

    ``Remark("{demand}: 2 stop-hours have no row", mentions=("demand",))`` is the string
    "`demand`: 2 stop-hours have no row" (the library's words), and ``.worded(names)`` names each
    setting as ``names`` calls it: the command line words it with its flag. Only the ``{name}`` of
    a mention is replaced, so other braces in the text (a stop's name) stay as they are.
    """

    template: str
    mentions: tuple[str, ...]

    def __new__(cls, template: str, mentions: tuple[str, ...] = ()) -> Remark:
        self = super().__new__(cls, _mention(template, tuple(mentions), {}))
        self.template, self.mentions = template, tuple(mentions)
        return self

    def worded(self, names: Mapping[str, str] | None = None) -> str:
        """The text, each setting named as ``names`` calls it (a flag), or in backquotes."""
        return _mention(self.template, self.mentions, names or {})

    def __reduce__(self) -> tuple[object, ...]:
        return (Remark, (self.template, self.mentions))


def worded(line: str, names: Mapping[str, str] | None = None) -> str:
    """A note or warning line as ``names`` words its settings (a :class:`Remark`), else as it is."""
    return line.worded(names) if isinstance(line, Remark) else line


class ScenarioError(SafestopError):
    """A scenario (built-in name, TOML file or in-memory model) is missing or invalid."""


class ConfigError(SafestopError):
    """An option, flag or experiment setting is invalid."""


class InfeasibleActionError(SafestopError):
    """A policy asked the plant for a speed or a departure that the rules forbid."""


class FieldError(ConfigError):
    """A :class:`ConfigError` that always names its field: a setting of a run or an experiment.

    The one field-carrying error, made with the field first (``FieldError("policy.params.gain",
    "must be ...")``); ``field`` may be a path (``policy.params.gain``). ``reason`` says what is
    wrong in the field's own words, with no command-line flag in it, so every command refuses the
    same setting with the same reason; the command line words it with its flag through
    :meth:`SafestopError.worded`.
    """

    field: str

    def __init__(self, field: str, reason: str, *, path: str | None = None, mentions: tuple[str, ...] = ()) -> None:
        super().__init__(reason, field=field, path=path, mentions=mentions)

    def at(self, field: str) -> FieldError:
        """The same error about the setting ``field`` (a policy given as ``policies`` or ``agent``).

        The path moves with it: ``policy.params.gain`` becomes ``agent.params.gain``.
        """
        path = self.path or self.field
        moved = field + path[len(self.field):] if path.startswith(self.field) else field
        return FieldError(field, self.reason, path=moved, mentions=self.mentions)

    def __reduce__(self) -> tuple[object, ...]:
        return (_rebuild_field, (self.field, self.reason, self.path, self.mentions))


def _rebuild_field(field: str, reason: str, path: str | None, mentions: tuple[str, ...] = ()) -> FieldError:
    return FieldError(field, reason, path=path, mentions=mentions)


class PathValueError(ValueError):
    """A validator's error about one field of a file, its dotted path carried as data.

    Raised inside pydantic validators (which wrap a ``ValueError``); the scenario's and the sweep's
    loaders read :attr:`path` from it instead of from the message. The message is
    "`path` reason".
    """

    def __init__(self, path: str, reason: str) -> None:
        self.path = path
        self.reason = reason
        super().__init__(f"`{path}` {reason}")
