"""Progress bars for long work, always on stderr: stdout carries results (and `--json` output)."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Any, TypeVar

from rich.console import Console
from rich.progress import Progress, ProgressColumn, track

T = TypeVar("T")
_STDERR = Console(stderr=True)


def progress(*columns: str | ProgressColumn, **kwargs: Any) -> Progress:
    return Progress(*columns, console=_STDERR, **kwargs)


def tracked(items: Iterable[T], description: str) -> Iterator[T]:
    yield from track(items, description=description, console=_STDERR)
