"""The project's one exception root: every error a user should see as a message derives from it."""

from __future__ import annotations


class HandMocapError(Exception):
    """A problem with the user's input, files or settings; ``str(error)`` names the file and the problem.

    The command line prints it on one line and exits non-zero; Blender operators turn it into
    ``self.report({'ERROR'}, ...)`` and ``{'CANCELLED'}``.
    """
