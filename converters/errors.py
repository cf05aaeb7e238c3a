"""One error type for bad input, so every CLI can print one clear line and exit with status 2."""

from __future__ import annotations

from pathlib import Path


class InputError(Exception):
    """Bad user input: names the file, the element and the fix.

    Formatted as ``FILE: ELEMENT: WHAT (fix: HINT)`` so a CLI prints it as one line on stderr.
    """

    def __init__(self, path: str | Path | None, element: str | None, message: str, hint: str | None = None):
        self.path = str(path) if path is not None else None
        self.element = element
        self.message = message
        self.hint = hint
        super().__init__(str(self))

    def __str__(self) -> str:
        parts = [p for p in (self.path, self.element) if p]
        text = ": ".join(parts + [self.message])
        if self.hint:
            text += f" (fix: {self.hint})"
        return text


def require_choice(value, choices, element: str, noun: str) -> None:
    """Raise ``ELEMENT: unknown NOUN 'value' (fix: use one of a, b, ...)`` unless ``value`` is in ``choices``."""
    if value not in choices:
        raise InputError(None, element, f"unknown {noun} {value!r}", f"use one of {', '.join(choices)}")
