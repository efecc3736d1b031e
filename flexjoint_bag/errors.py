"""The bag package's error."""

from __future__ import annotations


class BagError(Exception):
    """A bag that cannot be created, written, read or repaired; the message says why."""
