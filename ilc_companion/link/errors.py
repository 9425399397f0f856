"""The error of the vehicle link (one line, with a fix)."""

from ..errors import CompanionError


class LinkError(CompanionError):
    """The vehicle cannot be reached, refused something, or stopped answering. One line, with a fix."""
