"""The start/close life cycle shared by the drivers' sources and simulators.

``with thing:`` starts it and closes it on the way out, whatever happened inside; ``close``
must be safe to call twice. Subclasses write ``start`` (when they have threads or
connections to set up) and ``close``.
"""

from __future__ import annotations

from types import TracebackType
from typing import Self


class Lifecycle:
    """Context-manager protocol over ``start()`` and ``close()``."""

    def start(self) -> Self:
        """Set up threads and connections; the default has nothing to start."""
        return self

    def close(self) -> None:
        """Stop and release everything; safe to call twice."""
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
