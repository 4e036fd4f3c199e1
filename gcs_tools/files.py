"""Atomic file writes: moved to :mod:`quadarm_common.files` (``sitl/`` needs them too); re-exported here."""

from quadarm_common.files import DEFAULT_MODE, atomic_write_bytes, atomic_write_text

__all__ = ["DEFAULT_MODE", "atomic_write_bytes", "atomic_write_text"]
