"""The error for bad user input (files, fields, options): the CLI prints it without a traceback."""

from __future__ import annotations


class InputError(ValueError):
    """Bad input. The message names the file (when there is one), the field and what was expected."""
