"""Exception classes shared by every layer of the project."""

from __future__ import annotations


class SMPCError(Exception):
    """Base class of every error raised on purpose by this project."""


class ValidationError(SMPCError, ValueError):
    """An argument, parameter or file field has a wrong value, shape or type.

    The message always names the offending field and says what was expected.
    It subclasses :class:`ValueError` so generic callers can catch it as such.

    Parameters
    ----------
    field
        Name of the offending argument or field (``"A"``, ``"params.Mp"``, ...).
    message
        What is wrong and what was expected.
    """

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        super().__init__(f"{field}: {message}")
