"""Progress bars on long work, shown only on an interactive terminal.

Every bar in the project comes from `progress_bar`: on a terminal it is a tqdm bar; when the
output is a file or a pipe (a log, CI, a test) it draws nothing, so logs hold no carriage
returns or cursor-movement codes.
"""
from __future__ import annotations

from tqdm import tqdm


def progress_bar(iterable=None, *, enabled: bool = True, **kwargs) -> tqdm:
    """tqdm(iterable, **kwargs), drawn when `enabled` and stderr is a terminal."""
    return tqdm(iterable, disable=None if enabled else True, **kwargs)
