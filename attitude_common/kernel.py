"""Kernels: the equations written once, as plain functions that numba can compile.

A *kernel* is a function of floats, ints, bools, tuples of them and numpy arrays, with no
Python objects, no exceptions on the hot path and no allocation it could avoid: the subset
of Python that ``numba.njit`` compiles. ``@kernel`` only records the function and returns it
unchanged, so the nodes call the very same function object as plain Python (no numba import,
no compile, no call overhead) and a compiled engine calls it compiled:

* ``@kernel`` marks a function as kernel source (the controller's law, the baselines, the
  plant: ``attitude_ctrl.law_kernels``, ``attitude_ctrl._vec3``, ``sim_plant.plant_kernel``).
* ``jit(fn)`` compiles an *entry point* (e.g. the campaign engine's trial loop) with
  ``numba.njit(cache=True)``; every recorded kernel is first made callable from compiled code
  (``numba.extending.register_jitable``), so the entry point's calls into the kernels are
  compiled from the same source, never from a port of it.

Cache: numba keys a cached entry point on its own file only, not on the kernels it calls;
the cache directory is therefore named after a hash of every kernel source file and of the
entry point's file (``cache_dir``), so an edit anywhere in a kernel starts a new cache. The
hash is of each file as this process loaded it (read when its first ``@kernel`` or
``@entry`` ran), and ``jit`` refuses (``KernelError``) a source file that changed on disk
since: otherwise the code compiled from the loaded functions would be cached under the
edited file's hash, and every later process would load that stale code for the new source. It is
``$ATTITUDE_KERNEL_CACHE`` or ``$XDG_CACHE_HOME/attitude_stack/kernels`` (default
``~/.cache/attitude_stack/kernels``). A kernel that cannot be compiled, or a cache directory
that cannot be written, raises ``KernelError`` naming the reason: no silent fallback to
interpreted code.

Compiled with ``error_model="numpy"``: numba's default (``"python"``) tests the divisor of
every float division so as to raise ZeroDivisionError as Python does. No kernel divides by
a number that can be zero: each divisor is either guarded (the shadow set at σ = 0, |σ|² > 1
before a switch) or validated positive (gains, periods). The tests cost ~10% of the campaign's
trial loop (0.457 → 0.413 CPU µs per trial-step over 120 trials of paper_dispersed, one
process, best of 3: issue 22's note of 2026-12-18). Were a divisor ever
zero, the compiled code would give inf or NaN, which the loops' non-finite checks refuse, where
the kernel run as Python raises. A hosted law's own functions are compiled with numba's
defaults (``attitude_campaign.batch``): a user's division by zero fails its trial, as it does
in Python.
"""

from __future__ import annotations

import hashlib
import inspect
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

__all__ = ["KernelError", "cache_dir", "compile_timed", "entry", "jit", "kernel", "kernels",
           "numba_reason"]

F = TypeVar("F", bound=Callable[..., Any])

#: numba options of every kernel and entry point compiled here (module docstring)
COMPILE_OPTIONS: dict[str, Any] = {"error_model": "numpy"}

_KERNELS: list[Callable[..., Any]] = []
_INLINE: set[int] = set()  # kernels numba inlines into their callers (``kernel(inline=True)``)
_REGISTERED: set[int] = set()
_LOADED: dict[str, bytes] = {}  # source file -> its bytes when this process first used it


def _loaded_source(fn: Callable[..., Any] | str) -> bytes:
    """The bytes of ``fn``'s source file (or of the file ``fn``) as first read here."""
    name = fn if isinstance(fn, str) else inspect.getfile(fn)
    if name not in _LOADED:
        _LOADED[name] = Path(name).read_bytes()
    return _LOADED[name]


class KernelError(RuntimeError):
    """A kernel could not be compiled or its compiled code not cached; the message says why."""


def kernel(fn: F | None = None, *, inline: bool = False) -> Any:
    """Record ``fn`` as kernel source and return it unchanged (see the module docstring).

    ``@kernel(inline=True)``: a thin wrapper (an argument reordering, a table row read) that
    numba inlines into its caller at compile time (``register_jitable(inline="always")``):
    measured on the campaign's trial loop, such wrappers called per sample cost ~5 % of it
    as calls (0.326 -> 0.310 µs per trial-step, one trial, best of 30, 2026-12-24).

    Parameters
    ----------
    fn : callable
        A numba-compatible function.
    inline : bool
        Inline it into its compiled callers.

    Returns
    -------
    callable
        ``fn`` itself (or, as ``kernel(inline=True)``, the decorator).
    """
    if fn is None:
        return lambda f: kernel(f, inline=inline)
    _loaded_source(fn)  # the file as it is imported
    _KERNELS.append(fn)
    if inline:
        _INLINE.add(id(fn))
    return fn


def entry(fn: F) -> F:
    """Mark ``fn`` as an entry point that ``jit`` compiles (its file is read as it is
    imported, as a kernel's); returns ``fn`` unchanged. Optional: ``jit`` reads an unmarked
    entry's file at its first call."""
    _loaded_source(fn)
    return fn


def kernels() -> tuple[Callable[..., Any], ...]:
    """Every function recorded by ``@kernel`` so far (in import order)."""
    return tuple(_KERNELS)


def _source_files(entry: Callable[..., Any]) -> list[str]:
    """The files of ``entry`` and of every kernel it calls, directly or through other
    kernels (the global names their code refers to): what its compiled code is made of.
    It depends on the source alone, not on which other modules happen to be imported (a
    law file loaded in one process and not in another must not change the cache of the
    campaign engine)."""
    recorded = {id(f) for f in _KERNELS}
    files = {inspect.getfile(entry), __file__}  # how kernels are compiled is part of it
    todo, seen = [entry], {id(entry)}
    while todo:
        fn = todo.pop()
        code = getattr(fn, "__code__", None)
        if code is None:
            continue
        names = set(code.co_names)
        for const in code.co_consts:  # nested functions (closures, comprehensions)
            if inspect.iscode(const):
                names.update(const.co_names)
        for name in names:
            target: Any = fn.__globals__.get(name)
            if target is not None and id(target) in recorded and id(target) not in seen:
                seen.add(id(target))
                files.add(inspect.getfile(target))
                todo.append(target)
    return sorted(files)


_loaded_source(__file__)


def cache_dir(entry: Callable[..., Any]) -> Path:
    """The compiled-code cache directory of ``entry`` (module docstring).

    Parameters
    ----------
    entry : callable
        The entry point to compile.

    Returns
    -------
    Path
        ``<root>/<python>-<numba>-<hash of the kernel sources>``.
    """
    import numba

    h = hashlib.sha256()
    for name in _source_files(entry):
        h.update(name.encode())
        h.update(_loaded_source(name))
    root = os.environ.get("ATTITUDE_KERNEL_CACHE")
    if not root:
        base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        root = str(Path(base) / "attitude_stack" / "kernels")
    tag = f"py{sys.version_info[0]}{sys.version_info[1]}-numba{numba.__version__}"
    return Path(root) / f"{tag}-{h.hexdigest()[:16]}"


def jit(entry: Callable[..., Any], cache: bool = True) -> Any:
    """``entry`` compiled with ``numba.njit(cache=True, **COMPILE_OPTIONS)``, the kernels it
    calls compiled with it.

    ``cache=False`` for an entry point that takes compiled functions as arguments (a hosted
    law's kernels: ``attitude_campaign.batch.compiled_entry``): numba's cache keys such code on the
    argument's name, not on its source, so an edited law could load stale code.

    Compilation itself happens at the first call (or ``dispatcher.compile(signature)``); a
    failure there is numba's error, which callers wrap in ``KernelError`` (``warm`` of the
    campaign engine does).

    Parameters
    ----------
    entry : callable
        A numba-compatible function calling kernels.

    Returns
    -------
    numba dispatcher
        Call it like ``entry``.

    Raises
    ------
    KernelError
        numba is not installed, a source file changed on disk since it was imported, or
        the cache directory cannot be created or written.
    """
    try:
        import numba
        from numba.extending import register_jitable
    except ImportError as exc:
        raise KernelError(f"the compiled engine needs numba ({exc}); install the pinned "
                          "requirements (make setup)") from None
    for name in _source_files(entry):
        if Path(name).read_bytes() != _loaded_source(name):
            raise KernelError(f"kernel source {name} changed on disk since this process "
                              "imported it: its compiled code would be cached under the new "
                              "source's name; restart the process")
    for fn in _KERNELS:
        if id(fn) not in _REGISTERED:
            if id(fn) in _INLINE:
                register_jitable(inline="always", **COMPILE_OPTIONS)(fn)
            else:
                register_jitable(**COMPILE_OPTIONS)(fn)
            _REGISTERED.add(id(fn))
    if not cache:
        return numba.njit(cache=False, **COMPILE_OPTIONS)(entry)
    where = cache_dir(entry)
    try:
        where.mkdir(parents=True, exist_ok=True)
        probe = where / f".probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise KernelError(f"kernel cache {where}: cannot be written ({exc}); set "
                          "ATTITUDE_KERNEL_CACHE to a writable directory") from None
    # numba fixes a dispatcher's cache path when the dispatcher is made: point it at ours
    # for this one and leave numba's global setting as it was
    config: Any = numba.config  # its settings are set at import from the environment
    old = config.CACHE_DIR
    config.CACHE_DIR = str(where)
    try:
        return numba.njit(cache=True, **COMPILE_OPTIONS)(entry)
    finally:
        config.CACHE_DIR = old


def compile_timed(dispatcher: Any, *args: Any) -> float:
    """Call ``dispatcher(*args)`` once (compiling it, or loading it from the cache) and
    return the wall time it took [s]; a compile failure raises ``KernelError``."""
    t0 = time.perf_counter()
    try:
        dispatcher(*args)
    except Exception as exc:  # numba's TypingError, LoweringError...: say which kernel
        raise KernelError(f"kernel {getattr(dispatcher, '__name__', dispatcher)} cannot be "
                          f"compiled: {type(exc).__name__}: {numba_reason(exc)}") from exc
    return time.perf_counter() - t0


def numba_reason(exc: BaseException) -> str:
    """The informative lines of numba's error (it opens with the pipeline step's name and
    colour codes), at most 400 characters."""
    import re

    text = re.sub(r"\x1b\[[0-9;]*m", "", str(exc))
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()
             and not ln.strip().startswith(("Failed in ", "During:", "File ", "^"))]
    return " | ".join(lines)[:400] or type(exc).__name__
