"""Exceptions that the command line turns into one-line messages.

Everything malinv raises on purpose is a :class:`MalinvError`: an :class:`InputError`
(bad input: exit status 2) or a :class:`ComputationError` (no answer: exit status 1).
``except malinv.MalinvError`` catches both. They keep the builtin bases they always
had (``ValueError``, ``RuntimeError``), and they pickle, so that a process pool or a
cluster hands them back intact.
"""

from __future__ import annotations


class MalinvError(Exception):
    """The base of every error malinv raises on purpose."""


class InputError(MalinvError, ValueError):
    """Bad input: a file, a field or a command-line value that malinv cannot use.

    The message names where the problem is (``source``: a file path or ``"command
    line"``; ``where``: a line number or field name) and what is wrong. The command
    line prints it on one line and exits with status 2.

    Parameters
    ----------
    source
        File path, or a description such as ``"command line"``.
    where
        Line (``"line 12"``) or field (``"mass_properties.weight"``), or ``None``.
    problem
        What is wrong, in plain words.
    """

    def __init__(self, source: str, where: str | None, problem: str) -> None:
        self.source = str(source)
        self.where = where
        self.problem = problem
        location = f"{self.source}: {where}" if where else self.source
        super().__init__(f"{location}: {problem}")

    def __reduce__(self):
        # Rebuild from the three parts (the default would pass the message alone):
        # an error must cross a process boundary intact, or a pool loses every result.
        return (type(self), (self.source, self.where, self.problem))


class IncompleteTrack(InputError):
    """A track with no header yet, or too few samples: a file still being written may
    become a good one (``malinv filter --follow`` waits for it)."""


class ComputationError(MalinvError, RuntimeError):
    """The computation could not give an answer (command-line exit status 1)."""


class MalinvWarning(UserWarning):
    """A caveat malinv raises itself (the command line prints it as one line)."""
