"""The command line's usage error, in a module of its own.

Importing `gateway.cli` limits the BLAS thread count as a side effect; the modules that only
need to refuse a bad argument (a layout file, a benchmark option) import `UsageError` from here
instead, and `gateway.cli` re-exports it.
"""

from __future__ import annotations

__all__ = ["UsageError"]


class UsageError(Exception):
    """A command-line argument outside its admissible range."""
