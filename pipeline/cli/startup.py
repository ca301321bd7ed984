"""A command's start-up and exit without the cyclic garbage collector's passes over them.

A mesh command imports numba, SQLAlchemy, scipy and the use cases lazily, then loads numba's CPU
target (its typing and lowering registries) at the first compiled call: some 250,000 objects that
live until the process ends. With the collector on, each of its passes while they are allocated
walks all those made so far, and the interpreter's exit walks them again several times; neither
can free any of them. :func:`imports` holds the collector over a command's imports and numba's
target set-up, then freezes what they allocated (``gc.freeze``: later passes skip it) and turns
the collector back on for the work; :func:`before_exit` freezes everything at the end of a
process's command so the exit's passes have nothing to walk. bench/speed/STARTUP.md has what each
saves. :func:`keep_freed_memory` has glibc keep the memory a command frees for its next arrays.

The collector is held once per process (the first command of a test process that calls
``main`` several times freezes what exists then; later calls find everything imported) and never
during a command's work: :func:`imports` always turns it back on, on an error too.
"""

from __future__ import annotations

import ctypes
import gc
import sys
from collections.abc import Iterator
from contextlib import contextmanager

_started = False  # a command has imported and frozen its start-up in this process


@contextmanager
def imports(*, compiled: bool = True) -> Iterator[None]:
    """Run a command's lazy imports with the collector held, then freeze what they allocated.

    ``compiled``: also set up numba's CPU target inside the hold (the command will call
    compiled kernels; the set-up is what its first call would pay). A no-op after the first
    command of the process, or when the collector is already off (the caller's choice).
    """
    global _started
    if _started or not gc.isenabled():
        yield
        return
    gc.disable()
    try:
        yield
        if compiled:
            from meshmark.core.kernels import target_ready

            target_ready()
        gc.freeze()
        _started = True
    finally:
        gc.enable()


def before_exit() -> None:
    """Freeze every object before the interpreter's exit, whose collections could free none of
    them worth freeing (the process's memory goes back whole). Only for a process that ends
    with this command: objects frozen are never collected."""
    gc.freeze()


# glibc's mallopt parameters (malloc.h) and the values a command's process sets
_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_THRESHOLD = -1, -2, -3
MMAP_THRESHOLD = 32 << 20  # the largest glibc takes on 64 bits (HEAP_MAX_SIZE / 2)
TRIM_THRESHOLD = 1 << 30
TOP_PAD = 64 << 20


def keep_freed_memory() -> bool:
    """Let glibc's allocator keep the memory a command frees for its next arrays, instead of
    giving it back to the kernel and faulting it in again, zeroed, page by page.

    A mesh command allocates and frees arrays of a few to tens of MB over and over (moved
    vertices, relabelled copies, samples' layouts); by default glibc maps each one afresh
    and unmaps it when freed, so every pass pays its page faults (system time).
    With allocations up to ``MMAP_THRESHOLD`` served from the heap and the heap's top trimmed
    only past ``TRIM_THRESHOLD``, freed blocks are reused. Only for a process that ends with its
    command (its memory goes back whole at exit; the peak does not grow: what is kept was in use).
    The values computed are untouched. bench/speed/EMBED_COST_S12.md has what it saves. False
    where there is no glibc ``mallopt`` (or it refused a value): nothing changes then."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return all([mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD), mallopt(_M_TRIM_THRESHOLD,
                TRIM_THRESHOLD), mallopt(_M_TOP_PAD, TOP_PAD)])  # fmt: skip
