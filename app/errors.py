"""Errors every layer may raise for bad input, so every interface answers them the same way.

A `UsageError` is the user's mistake (a value out of range, a name that does not exist, a
segment another process holds): the CLI prints its message as one line and exits with status 2,
the server answers 4xx. Its message names the field (or the resource) and what is allowed.
"""

from __future__ import annotations


class UsageError(ValueError):
    """Bad input from the user: reported in one line (exit status 2, or a 4xx), nothing changed."""
