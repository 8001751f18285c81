"""What every numba kernel of the project shares: BLAS/LAPACK bindings and a cache guard.

:func:`lapack_routine` binds a routine of scipy's Cython BLAS/LAPACK, so that a
kernel calls the very routine numpy or scipy calls (same flags, sizes and memory
layout) and its products are theirs bit for bit. :func:`drop_stale_cache` guards
numba's disk cache against edits of the kernels a kernel inlines from another
file. hqp's cascade kernels and coop's controller, dynamics and contact kernels
both use them.
"""

from __future__ import annotations

import functools
from pathlib import Path

import llvmlite.binding
from numba import types
from numba.extending import get_cython_function_address


@functools.cache
def lapack_routine(
    module: str, name: str, arguments: int, returns: types.Type = types.void
) -> types.ExternalFunction:
    """A scipy Cython BLAS/LAPACK routine (Fortran style: every argument a pointer).

    Bound by symbol name (the address registered with LLVM at import), not as a
    ctypes pointer, so that the kernels that call it can be cached on disk.

    Args:
        module: ``"blas"`` or ``"lapack"`` (``scipy.linalg.cython_blas`` or ``cython_lapack``).
        name: The routine, e.g. ``"dgemv"``.
        arguments: How many arguments it takes (all pointers).
        returns: Its numba return type (``types.void`` for a subroutine).

    Returns:
        The external function, to call from a kernel with ``array.ctypes`` arguments.
    """
    symbol = f"coop_hqp_{module}_{name}"
    address = get_cython_function_address(f"scipy.linalg.cython_{module}", name)
    llvmlite.binding.add_symbol(symbol, address)
    return types.ExternalFunction(symbol, returns(*([types.voidptr] * arguments)))


def drop_stale_cache(module_file: str, *dependencies: str) -> None:
    """Drop ``module_file``'s cached kernels if a module they inline changed since.

    numba's disk cache (``cache=True``) keys a kernel on its own source file
    only: a kernel that inlines kernels of another file would keep running
    their old code after that file is edited. A stamp file beside the cache
    records the dependencies' modification times; when they differ, the
    module's cached kernels are deleted and the stamp rewritten. Call it at the
    top of the dependent module, before its kernels are defined. The common
    case reads one small file and lists no directory, so that every process
    allocates alike (campaign workers rely on identical heaps, see
    ``benchmarks/campaign/worker.py``).

    Args:
        module_file: The dependent module's ``__file__``.
        dependencies: The ``__file__`` of each module whose kernels it inlines.
    """
    source = Path(module_file)
    cache = source.parent / "__pycache__"
    stamp = cache / f"{source.stem}.dependencies"
    try:
        current = " ".join(str(Path(path).stat().st_mtime_ns) for path in dependencies)
        if stamp.is_file() and stamp.read_text() == current:
            return
        for cached in cache.glob(f"{source.stem}.*.nb[ic]"):
            cached.unlink(missing_ok=True)
        cache.mkdir(exist_ok=True)
        stamp.write_text(current)
    except OSError:  # a read-only install: numba keeps its cache elsewhere, untouched here
        pass
