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
  array (:func:`type_arrays_without_numpy_ma`);
* 3-8 ms per cached function parsing its LLVM bitcode (kept for linking it into new code) and
  listing the symbols it defines, 20-30 ms of a command
  (:func:`load_libraries_without_parsing_bitcode`);
* about 0.2 ms per compiled function setting up its cache (finding the cache folder, checking
  that it is writable with a temporary file) when it is declared, though a command calls a
  few of the ~90 (:func:`set_up_caches_on_first_use`).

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
_RUNTIME_HEADER = b"ffopt numba runtime module 3\n"  # sealed: two lengths, the code (_sealed)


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
        with (
            self._guard_against_spurious_io_errors(),
            _rebuilding_envs(environment, lazy_envs),
            _loading_ffopt(),
        ):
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


#: How many of ffopt's cached functions are being loaded right now (under numba's compiler
#: lock: one thread at a time).
_FFOPT_LOADS = [0]


@contextlib.contextmanager
def _loading_ffopt():
    """Inside the block, a library numba unserializes is one of ffopt's cached functions."""
    _FFOPT_LOADS[0] += 1
    try:
        yield
    finally:
        _FFOPT_LOADS[0] -= 1


#: The file that lists the symbols a cached library defines, named by its bitcode's SHA-256.
SYMBOLS_PREFIX = "ffopt-symbols-"
_SYMBOLS_HEADER = b"ffopt defined symbols 1\n"  # sealed: the names (_sealed)
#: A driver defines a few hundred symbols; a larger file is not one ffopt wrote.
_SYMBOLS_MAX_BYTES = 1 << 22


def load_libraries_without_parsing_bitcode() -> bool:
    """Load ffopt's cached machine code without parsing its LLVM bitcode; True when installed
    (or already).

    numba keeps each cached function as its object code and the bitcode of its module.  On
    loading, it parses the bitcode (an LLVM module, needed only to link the function into code
    compiled later) and walks it for the names it defines (``JitEngine._defined_symbols``, by
    which numba finds a function's address): 3-8 ms a function, 20-30 ms of a warm command.
    Here the names are kept in a small file beside the kernel's cache, named by the bitcode's
    SHA-256 (so they are those numba lists, for exactly that bitcode), and the bitcode is
    parsed only if something links the function into new code (:func:`_lazy_library_class`).
    The first load of each function does what numba does and writes the file; a missing or
    damaged file means numba's way again.  Other code than ffopt's is loaded by numba.
    """
    from numba.core import codegen

    library_class = getattr(codegen, "JITCodeLibrary", None)
    engine_class = getattr(codegen, "JitEngine", None)
    unserialize = getattr(library_class, "_unserialize", None)
    if unserialize is None or getattr(unserialize, "ffopt", False):
        return unserialize is not None
    numba_unserialize = getattr(unserialize, "__func__", None)
    code = getattr(numba_unserialize, "__code__", None)
    needed = {"create_library", "enable_object_caching", "_set_compiled_object", "parse_bitcode",
              "_shared_module", "_finalize_final_module", "_load_defined_symbols"}  # fmt: skip
    if code is None or not needed <= set(code.co_names):
        return False
    if not hasattr(engine_class, "_load_defined_symbols"):
        return False

    def _unserialize(cls, codegen_, state):
        name, kind, data = state
        folder = _kernel_cache_folder() if _FFOPT_LOADS[0] and kind == "object" else None
        if folder is None:
            return numba_unserialize(cls, codegen_, state)
        object_code, shared_bitcode = data
        path = folder / f"{SYMBOLS_PREFIX}{hashlib.sha256(shared_bitcode).hexdigest()[:40]}"
        symbols = _read_symbols(path)
        engine = codegen_._engine
        if symbols is None or not hasattr(engine, "_defined_symbols"):
            library = numba_unserialize(cls, codegen_, state)
            _write_symbols(path, defined_symbols(library._shared_module))
            return library
        library = codegen_.create_library(name)
        library.enable_object_caching()
        library._set_compiled_object(object_code)
        library.__class__ = _lazy_library_class(type(library))
        library._ffopt_bitcode = shared_bitcode  # parsed if it is ever linked
        library._finalize_final_module()
        engine._defined_symbols |= symbols  # what numba's _load_defined_symbols adds
        return library

    _unserialize.ffopt = True
    library_class._unserialize = classmethod(_unserialize)
    return True


def defined_symbols(module) -> set[str]:
    """The names an LLVM module defines, as numba's ``JitEngine._load_defined_symbols`` lists
    them (functions and global variables that are not declarations)."""
    return {value.name for values in (module.functions, module.global_variables)
            for value in values if not value.is_declaration}  # fmt: skip


_LAZY_CLASSES: dict[type, type] = {}


def _lazy_library_class(base: type) -> type:
    """``base`` (numba's library class) with ``_shared_module`` parsed from the bitcode kept
    as ``_ffopt_bitcode`` on first use (numba reads it only to link the library into new
    code); set, it is stored as numba stores it."""
    if base not in _LAZY_CLASSES:
        import llvmlite.binding as ll

        def get(self):
            state = self.__dict__
            bitcode = state.pop("_ffopt_bitcode", None)
            if bitcode is not None:
                state["_shared_module"] = ll.parse_bitcode(bitcode)
            return state.get("_shared_module")

        def set_(self, value):
            self.__dict__.pop("_ffopt_bitcode", None)
            self.__dict__["_shared_module"] = value

        _LAZY_CLASSES[base] = type(base.__name__, (base,), {
            "_shared_module": property(get, set_), "__module__": base.__module__,
            "__qualname__": base.__qualname__})  # fmt: skip
    return _LAZY_CLASSES[base]


def _read_symbols(path: Path) -> set[str] | None:
    """The names in a symbols file, or None (missing, not a regular file, too large, or
    damaged: :func:`_unsealed`)."""
    body = _unsealed(path, _SYMBOLS_HEADER, _SYMBOLS_MAX_BYTES)
    if body is None:
        return None
    try:
        names = body.decode()
    except UnicodeDecodeError:
        return None
    return set(names.split("\n")) if names else set()


def _write_symbols(path: Path, names: set[str]) -> None:
    """Store the names atomically (best effort), as the runtime file is stored."""
    _write_atomically(path, _sealed(_SYMBOLS_HEADER, "\n".join(sorted(names)).encode()))


def set_up_caches_on_first_use() -> bool:
    """Set up the on-disk cache of each of ffopt's compiled functions when it is first used,
    not when it is declared; True when installed (or already).

    numba's ``Dispatcher.enable_caching`` (``cache=True``) makes the function's
    ``FunctionCache`` at once: it finds the cache folder, creates it and checks that it is
    writable by creating a temporary file in it.  ffopt declares about 90 compiled functions
    (every estimator's) and a command calls a few, so that was 13-15 ms of every command.
    Here an ffopt function gets a stand-in (:class:`_CacheOnFirstUse`) that makes numba's
    ``FunctionCache`` the first time anything asks it for something (a load, a save, its
    index), so the cache is numba's own from then on; other functions are numba's as before.
    """
    from numba.core import caching, dispatcher

    cls = getattr(dispatcher, "Dispatcher", None)
    enable = getattr(cls, "enable_caching", None)
    function_cache = getattr(caching, "FunctionCache", None)
    code = getattr(enable, "__code__", None)
    if function_cache is None or code is None:
        return False
    if getattr(enable, "ffopt", False):
        return True
    if not {"FunctionCache", "py_func", "_cache"} <= set(code.co_names):
        return False

    def enable_caching(self):
        if not str(getattr(self.py_func, "__module__", "")).startswith("ffopt."):
            return enable(self)
        self._cache = _CacheOnFirstUse(function_cache, self.py_func)
        return None

    enable_caching.ffopt = True
    cls.enable_caching = enable_caching
    return True


class _CacheOnFirstUse:
    """numba's ``FunctionCache`` of ``py_func``, made by ``make(py_func)`` when one of its
    attributes is first asked for (:func:`set_up_caches_on_first_use`)."""

    __slots__ = ("_made", "_make", "_py_func")

    def __init__(self, make, py_func):
        self._make = make
        self._py_func = py_func
        self._made = None

    def __getattr__(self, name):
        if self._made is None:
            self._made = self._make(self._py_func)
        return getattr(self._made, name)


def _kernel_cache_folder() -> Path | None:
    """The folder of the kernel's numba cache (where the runtime module and the symbols files
    are kept), or None where numba has no cache for it."""
    try:
        locator = numba_cache_locator(PACKAGE / "kernel" / "stages.py")
    except LookupError:
        return None
    return None if locator is None else Path(locator.get_cache_path())


def _runtime_file(codegen) -> Path | None:
    """Where the compiled runtime module for this numba, llvmlite and CPU is kept: beside the
    kernel's numba cache; None where numba has no cache for it."""
    import llvmlite
    import numba

    folder = _kernel_cache_folder()
    if folder is None:
        return None
    key = repr((numba.__version__, llvmlite.__version__, sys.version, codegen.magic_tuple()))
    digest = hashlib.sha256(key.encode()).hexdigest()[:20]
    return folder / f"{RUNTIME_PREFIX}{digest}.bin"


#: The runtime module is about 6 KB; a larger file is not one ffopt wrote.
_RUNTIME_MAX_BYTES = 1 << 24


def _read_runtime(path: Path) -> tuple[bytes, bytes] | None:
    """The module's object code and bitcode, or None (missing, not a regular file, larger than
    :data:`_RUNTIME_MAX_BYTES`, short or damaged: the header, a SHA-256 of the rest and both
    lengths are checked)."""
    body = _unsealed(path, _RUNTIME_HEADER, _RUNTIME_MAX_BYTES)
    if body is None or len(body) < 16:
        return None
    n_object, n_bitcode = int.from_bytes(body[:8], "little"), int.from_bytes(body[8:16], "little")
    if not n_object or not n_bitcode or len(body) != 16 + n_object + n_bitcode:
        return None
    return body[16 : 16 + n_object], body[16 + n_object :]


def _sealed(header: bytes, body: bytes) -> list[bytes]:
    """The parts of a file ffopt keeps beside numba's cache: ``header``, the SHA-256 of
    ``body``, ``body`` (read back by :func:`_unsealed`)."""
    return [header, hashlib.sha256(body).digest(), body]


def _unsealed(path: Path, header: bytes, limit: int) -> bytes | None:
    """The body of a file :func:`_sealed` made, or None: missing, not a regular file, larger
    than ``limit`` (:func:`_read_checked`), another header, short, or a SHA-256 that does not
    match."""
    data = _read_checked(path, limit)
    start = len(header) + 32
    if data is None or len(data) < start or not data.startswith(header):
        return None
    body = data[start:]
    return body if hashlib.sha256(body).digest() == data[start - 32 : start] else None


def _read_checked(path: Path, limit: int) -> bytes | None:
    """The bytes of ``path`` if it is a regular file of at most ``limit`` bytes, else None.
    Opened without blocking and checked before reading, so a FIFO or device planted at the
    path is never read."""
    try:
        with os.fdopen(os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0)), "rb") as file:
            if not stat.S_ISREG(os.fstat(file.fileno()).st_mode):
                return None
            data = file.read(limit + 1)
    except OSError:
        return None
    return data if len(data) <= limit else None


def _write_runtime(path: Path, object_code: bytes, bitcode: bytes) -> None:
    """Store the module atomically (:func:`_write_atomically`), removing the files of other
    numbas or CPUs."""
    with contextlib.suppress(OSError):
        for stale in path.parent.glob(f"{RUNTIME_PREFIX}*.bin"):  # another numba's or CPU's
            if stale != path:
                stale.unlink(missing_ok=True)
    lengths = len(object_code).to_bytes(8, "little") + len(bitcode).to_bytes(8, "little")
    _write_atomically(path, _sealed(_RUNTIME_HEADER, lengths + object_code + bitcode))


def _write_atomically(path: Path, parts: list[bytes]) -> None:
    """Write ``parts`` to ``path`` through a new temporary file renamed over it; best effort.
    The temporary file is created exclusively, so nothing already at its name (a link
    included) is followed."""
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        with os.fdopen(fd, "wb") as out:
            for part in parts:
                out.write(part)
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
    """Install the loader, the runtime module's cache, the array typing, the libraries'
    symbols and the caches' set-up on first use (each where numba has what it relies on)."""
    load_cached_code_without_refresh()
    cache_runtime_module()
    type_arrays_without_numpy_ma()
    load_libraries_without_parsing_bitcode()
    set_up_caches_on_first_use()
