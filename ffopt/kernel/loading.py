"""What numba does in every process before cached machine code runs, made cheaper.

A warm command (``ffopt run``, a sweep) loads ffopt's compiled drivers from numba's cache.
Before the first of them runs, numba itself spent, in every process (this machine):

* 0.5-0.9 s refreshing its target context, which imports all of numba's implementations with
  scipy's BLAS bindings; cached code needs none of it (:func:`load_cached_code_without_refresh`);
* 25-40 ms compiling its runtime's own LLVM module (the NRT's atomic reference counts), the
  same module in every process (:func:`cache_runtime_module`);
* 30-35 ms importing ``numba.np.arrayobj`` (with ``numba.cpython.charseq``) for no other reason
  than that the cached code's environments name it as their module (:func:`_rebuild_env`);
* 35-50 ms importing ``numpy.ma``, to check that an array passed inside a tuple is not a masked
  array (:func:`type_arrays_without_numpy_ma`).

Each replacement is installed by :func:`prepare_loading` only where numba has exactly what it
relies on, and each keeps numba's own behaviour for everything else (other code, other
types, a compile); the results are the same machine code running on the same data.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import stat
import sys
from pathlib import Path

from ffopt.kernel.environment import PACKAGE, numba_cache_locator

#: The file that holds numba's runtime module, compiled (in the cache folder of the kernel).
RUNTIME_PREFIX = "ffopt-numba-runtime-"
_RUNTIME_HEADER = b"ffopt numba runtime module 2\n"  # then two lengths, a SHA-256, the data


def load_cached_code_without_refresh() -> bool:
    """Let numba load ffopt's cached machine code without refreshing its target context first;
    True when the loader was replaced (or already had been).

    numba's ``Cache.load_overload`` refreshes the target context before every load.  The
    first refresh imports all of numba's implementations (``numba.np.linalg``, ``arraymath``,
    the typed containers, ...) with scipy's BLAS bindings: 0.5-0.9 s of every command that
    runs compiled code, though a cached function is machine code that needs only numba's
    runtime (NRT) initialised, which is done here.  Every compile refreshes both contexts
    itself (numba's ``CompilerBase``), so a cache miss still sees every registry.  Only
    functions defined in ffopt load this way, their environments rebuilt without importing
    numba's modules (:func:`_rebuild_env`); numba without the methods this relies on keeps
    its own loader.
    """
    from numba.core import caching, environment
    from numba.core.runtime import nrt

    cache = getattr(caching, "Cache", None)
    needed = ("load_overload", "_load_overload", "_guard_against_spurious_io_errors")
    if cache is None or not all(hasattr(cache, name) for name in needed):
        return False
    if getattr(cache.load_overload, "ffopt", False):
        return True
    if not hasattr(getattr(nrt, "rtsys", None), "initialize"):
        return False
    numba_load = cache.load_overload
    lazy_envs = _environments_rebuildable(environment)

    def load_overload(self, sig, target_context):
        if not str(getattr(self._py_func, "__module__", "")).startswith("ffopt."):
            return numba_load(self, sig, target_context)
        nrt.rtsys.initialize(target_context)
        with self._guard_against_spurious_io_errors(), _rebuilding_envs(environment, lazy_envs):
            return self._load_overload(sig, target_context)
        return None  # the guard swallowed a spurious I/O error: compile instead

    load_overload.ffopt = True
    cache.load_overload = load_overload
    return True


def _environments_rebuildable(environment) -> bool:
    """Whether numba's ``_rebuild_env`` is the one :func:`_rebuild_env` stands in for."""
    rebuild = getattr(environment, "_rebuild_env", None)
    code = getattr(rebuild, "__code__", None)
    return (
        code is not None
        and code.co_varnames[:3] == ("modname", "consts", "env_name")
        and callable(getattr(environment, "lookup_environment", None))
        and hasattr(getattr(environment, "Environment", None), "_memo")
    )


def _rebuild_env(modname, consts, env_name):
    """numba's ``environment._rebuild_env`` (unpickling a cached function's environment),
    except that a module of numba's own not yet imported is not imported for it.

    An environment holds the constants the machine code boxes (kept as cached) and, as
    ``globals``, its module's namespace, which only object-mode code reads; ffopt's code and
    the numba implementations inlined into it are nopython code.  The environments of those
    implementations name ``numba.np.arrayobj`` and the like, whose import (30-35 ms) would
    otherwise be the only use of them in a warm process.  Such an environment gets a
    namespace holding its module's name (numba's mark of a cacheable environment).
    """
    from numba.core import environment

    found = environment.lookup_environment(env_name)
    if found is not None:
        return found
    module = sys.modules.get(modname)
    if module is None and not str(modname).startswith("numba."):
        import importlib

        module = importlib.import_module(modname)
    namespace = module.__dict__ if module is not None else {"__name__": modname}
    env = environment.Environment(namespace)
    env.consts[:] = consts
    env.env_name = env_name
    environment.Environment._memo[env_name] = env
    return env


@contextlib.contextmanager
def _rebuilding_envs(environment, applies: bool):
    """numba's ``_rebuild_env`` replaced by :func:`_rebuild_env` inside the block (a cached
    function's pickle names it, and is read while the block runs under numba's compiler
    lock)."""
    if not applies:
        yield
        return
    numba_rebuild = environment._rebuild_env
    environment._rebuild_env = _rebuild_env
    try:
        yield
    finally:
        environment._rebuild_env = numba_rebuild


def type_arrays_without_numpy_ma() -> bool:
    """Type a plain ``numpy.ndarray`` for numba without importing ``numpy.ma``; True when
    installed (or already).

    numba's ``typeof`` of an array (used for the arrays inside a tuple argument: the kernel's
    array groups) begins with ``isinstance(val, np.ma.MaskedArray)``, which imports
    ``numpy.ma`` (35-50 ms) the first time.  An object whose type is exactly
    ``numpy.ndarray`` is not a masked array; it is typed here as numba types it (dtype,
    dimensions, layout, read-only flag), and every other object by numba's own function.
    """
    import numpy as np
    from numba.core import types
    from numba.core.typing import typeof
    from numba.np import numpy_support

    registry = getattr(typeof, "typeof_impl", None)
    if registry is None or not hasattr(registry, "dispatch"):
        return False
    numba_typeof = registry.dispatch(np.ndarray)
    if getattr(numba_typeof, "ffopt", False):
        return True
    if not all(hasattr(numpy_support, name) for name in ("from_dtype", "map_layout")):
        return False

    def typeof_ndarray(val, c):
        if type(val) is not np.ndarray:
            return numba_typeof(val, c)
        try:
            dtype = numpy_support.from_dtype(val.dtype)
        except Exception:  # numba's own message for a dtype it does not support
            return numba_typeof(val, c)
        return types.Array(dtype, val.ndim, numpy_support.map_layout(val),
                           readonly=not val.flags.writeable)  # fmt: skip

    typeof_ndarray.ffopt = True
    typeof_ndarray.numba_typeof = numba_typeof
    registry.register(np.ndarray)(typeof_ndarray)
    return True


def _runtime_file(codegen) -> Path | None:
    """Where the compiled runtime module for this numba, llvmlite and CPU is kept: beside the
    kernel's numba cache; None where numba has no cache for it."""
    import llvmlite
    import numba

    try:
        locator = numba_cache_locator(PACKAGE / "kernel" / "stages.py")
    except LookupError:
        return None
    if locator is None:
        return None
    key = repr((numba.__version__, llvmlite.__version__, sys.version, codegen.magic_tuple()))
    digest = hashlib.sha256(key.encode()).hexdigest()[:20]
    return Path(locator.get_cache_path()) / f"{RUNTIME_PREFIX}{digest}.bin"


#: The runtime module is about 6 KB; a larger file is not one ffopt wrote.
_RUNTIME_MAX_BYTES = 1 << 24


def _read_runtime(path: Path) -> tuple[bytes, bytes] | None:
    """The module's object code and bitcode, or None (missing, not a regular file, larger than
    :data:`_RUNTIME_MAX_BYTES`, short or damaged: the header, both lengths and a SHA-256 of
    the rest are checked).  Opened without blocking and checked before reading, so a FIFO or
    device planted at the path is never read."""
    try:
        with os.fdopen(os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0)), "rb") as file:
            if not stat.S_ISREG(os.fstat(file.fileno()).st_mode):
                return None
            data = file.read(_RUNTIME_MAX_BYTES + 1)
    except OSError:
        return None
    start = len(_RUNTIME_HEADER) + 48
    if not start <= len(data) <= _RUNTIME_MAX_BYTES or not data.startswith(_RUNTIME_HEADER):
        return None
    lengths, digest, body = data[start - 48 : start - 32], data[start - 32 : start], data[start:]
    n_object, n_bitcode = (
        int.from_bytes(lengths[:8], "little"),
        int.from_bytes(lengths[8:], "little"),
    )
    if not n_object or not n_bitcode or len(body) != n_object + n_bitcode:
        return None
    if hashlib.sha256(body).digest() != digest:
        return None
    return body[:n_object], body[n_object:]


def _write_runtime(path: Path, object_code: bytes, bitcode: bytes) -> None:
    """Store the module atomically (a new temporary file, then renamed over the path); best
    effort.  The temporary file is created exclusively, so nothing already at its name (a
    link included) is followed."""
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        for stale in path.parent.glob(f"{RUNTIME_PREFIX}*.bin"):  # another numba's or CPU's
            if stale != path:
                stale.unlink(missing_ok=True)
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        with os.fdopen(fd, "wb") as out:
            out.write(_RUNTIME_HEADER)
            out.write(len(object_code).to_bytes(8, "little"))
            out.write(len(bitcode).to_bytes(8, "little"))
            out.write(hashlib.sha256(object_code + bitcode).digest())
            out.write(object_code)
            out.write(bitcode)
        os.replace(tmp, path)
    except OSError:
        with contextlib.suppress(OSError):
            if tmp.is_file() and not tmp.is_symlink():
                tmp.unlink()


def cache_runtime_module() -> bool:
    """Keep numba's runtime module compiled on disk; True when installed (or already).

    numba's ``rtsys.initialize`` compiles the runtime's LLVM module (atomic reference counts,
    the meminfo accessors) in every process, 25-40 ms.  The module is the same for a given
    numba, llvmlite and CPU, so here it is compiled once, kept beside the kernel's cache as
    its object code and bitcode (as numba keeps a cached function's), and loaded as numba loads
    a cached library (about 5 ms).  A missing or damaged file, or a cache that cannot be
    written, just means compiling as numba does.
    """
    from numba.core.runtime import nrtdynmod

    numba_compile = getattr(nrtdynmod, "compile_nrt_functions", None)
    if numba_compile is None or not hasattr(nrtdynmod, "create_nrt_module"):
        return False
    if getattr(numba_compile, "ffopt", False):
        return True

    def compile_nrt_functions(ctx):
        codegen = ctx.codegen()
        needed = ("unserialize_library", "magic_tuple")
        if not all(hasattr(codegen, name) for name in needed):
            return numba_compile(ctx)
        path = _runtime_file(codegen)
        if path is None:  # no cache to keep it in: numba's own
            return numba_compile(ctx)
        stored = _read_runtime(path)
        if stored is not None:
            try:
                return codegen.unserialize_library(("nrt", "object", stored))
            except Exception:  # not loadable after all: compile it
                pass
        ir_module, library = nrtdynmod.create_nrt_module(ctx)
        library.enable_object_caching()
        library.add_ir_module(ir_module)
        library.finalize()
        _, _, (object_code, bitcode) = library.serialize_using_object_code()
        _write_runtime(path, object_code, bitcode)
        return library

    compile_nrt_functions.ffopt = True
    nrtdynmod.compile_nrt_functions = compile_nrt_functions
    return True


def prepare_loading() -> None:
    """Install the loader, the runtime module's cache and the array typing (each where numba
    has what it relies on)."""
    load_cached_code_without_refresh()
    cache_runtime_module()
    type_arrays_without_numpy_ma()
