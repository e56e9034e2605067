"""The error raised for bad scene input: it names the file, the JSON path and what was expected."""

from __future__ import annotations

from ..errors import InputError


class SceneError(InputError):
    """Invalid scene input.

    Attributes
    ----------
    file : str or None
        The file that holds the bad input.
    field : str
        JSON path of the field, e.g. ``$.objects[2].shape.size``.
    expected : str
        What was expected there (and what was found).
    """

    def __init__(self, file: str | None, field: str, expected: str) -> None:
        self.file = None if file is None else str(file)
        self.field = field
        self.expected = expected
        where = self.file if self.file is not None else "<scene>"
        super().__init__(f"{where}: {field}: {expected}")
