"""What numba does before cached code runs, made cheaper (ffopt.kernel.loading): each
replacement gives what numba's own gives."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from numba.core.typing import typeof

import ffopt.kernel  # noqa: F401  (installs the replacements)
from ffopt.kernel import loading
from tests.conftest import ROOT

numbas_typeof = typeof.typeof_impl.dispatch(np.ndarray).numba_typeof


def _arrays():
    base = np.arange(24.0).reshape(4, 6)
    readonly = base.copy()
    readonly.flags.writeable = False
    return {
        "C": base,
        "F": np.asfortranarray(base),
        "strided": base[:, ::2],
        "0-d": np.array(3.0),
        "1-d int64": np.arange(5),
        "uint64": np.zeros(3, dtype=np.uint64),
        "bool": np.zeros((2, 2), dtype=bool),
        "complex": np.zeros(2, dtype=complex),
        "read-only": readonly,
        "empty": np.empty((0, 3)),
        "record": np.zeros(2, dtype=[("a", "f8"), ("b", "i4")]),
        "float16": np.zeros(2, dtype=np.float16),
        "object": np.array(["a", None], dtype=object),
    }


@pytest.mark.parametrize("name", sorted(_arrays()))
def test_an_array_is_typed_as_numba_types_it(name):
    array = _arrays()[name]
    for purpose in (typeof.Purpose.argument, typeof.Purpose.constant):
        context = typeof._TypeofContext(purpose)
        assert typeof.typeof_impl(array, context) == numbas_typeof(array, context)
        assert typeof.typeof(array, purpose) == numbas_typeof(array, context)


def test_a_masked_array_or_an_unsupported_dtype_gets_numbas_own_error():

    from numba.core import errors

    with pytest.raises(errors.NumbaTypeError, match="MaskedArray"):
        typeof.typeof(np.ma.masked_array([1.0, 2.0]), typeof.Purpose.argument)
    with pytest.raises(errors.NumbaValueError, match="Unsupported array dtype"):
        typeof.typeof(np.zeros(2, dtype="V3"), typeof.Purpose.argument)


_RUNTIME = """
import sys
import numpy as np
import ffopt.kernel
from numba.core.runtime import nrtdynmod
if sys.argv[1] == "stored only":  # compiling the runtime module would fail
    def refuse(ctx):
        raise AssertionError("the runtime module was compiled")
    nrtdynmod.create_nrt_module = refuse
import numba
print(numba.njit(lambda n: np.ones(n).sum())(5))
"""


def test_numbas_runtime_module_is_compiled_once_then_loaded(tmp_path):
    """The first process compiles numba's runtime module and stores it in the kernel's cache;
    the next loads it (compiling it there fails) and runs code that allocates; a damaged
    file is compiled again and replaced."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "NUMBA_CACHE_DIR": str(tmp_path)}

    def child(mode):
        return subprocess.run([sys.executable, "-c", _RUNTIME, mode], cwd=ROOT, env=env,
                              capture_output=True, text=True)  # fmt: skip

    first = child("compile")
    assert first.returncode == 0, first.stderr
    stored = list(tmp_path.rglob(f"{loading.RUNTIME_PREFIX}*.bin"))
    assert len(stored) == 1
    assert loading._read_runtime(stored[0]) is not None
    loaded = child("stored only")
    assert loaded.returncode == 0, loaded.stderr
    assert loaded.stdout.split() == ["5.0"]
    data = stored[0].read_bytes()
    flipped = bytearray(data)
    flipped[-100] ^= 1  # one bit of the object code or bitcode
    stored[0].write_bytes(bytes(flipped))
    assert loading._read_runtime(stored[0]) is None
    stored[0].write_bytes(data[:100])  # cut short
    assert loading._read_runtime(stored[0]) is None
    assert child("stored only").returncode != 0  # nothing usable: it compiles
    again = child("compile")
    assert again.returncode == 0 and again.stdout.split() == ["5.0"], again.stderr
    assert loading._read_runtime(stored[0]) is not None


@pytest.mark.parametrize(
    "garbage",
    [b"", loading._RUNTIME_HEADER, b"x" * 64, loading._RUNTIME_HEADER + bytes(48) + b"x" * 10],
)
def test_a_garbled_runtime_file_reads_as_missing(tmp_path, garbage):
    path = tmp_path / "runtime.bin"
    path.write_bytes(garbage)
    assert loading._read_runtime(path) is None
    assert loading._read_runtime(tmp_path / "missing.bin") is None


def test_a_special_file_or_a_link_at_the_runtime_files_names_is_never_read_or_followed(tmp_path):
    """A FIFO at the runtime file's path reads as missing at once (it would block a plain
    read), a large file as missing; writing replaces the FIFO with the module and never
    writes through a link planted at the temporary name."""
    path = tmp_path / f"{loading.RUNTIME_PREFIX}test.bin"
    os.mkfifo(path)
    assert loading._read_runtime(path) is None  # returns: the FIFO is opened without blocking
    loading._write_runtime(path, b"object", b"bitcode")
    assert loading._read_runtime(path) == (b"object", b"bitcode")
    big = tmp_path / "big.bin"
    big.write_bytes(loading._RUNTIME_HEADER + bytes(loading._RUNTIME_MAX_BYTES))
    assert loading._read_runtime(big) is None
    victim = tmp_path / "victim"
    victim.write_bytes(b"keep")
    link = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    link.symlink_to(victim)
    loading._write_runtime(path, b"other", b"code")
    assert victim.read_bytes() == b"keep" and link.is_symlink()


_SYMBOLS = """
import json, sys
import llvmlite.binding as ll
import numpy as np
import ffopt.kernel
from ffopt.simulation.streams import pcg64_fill, pcg64_state
from ffopt.simulation.noise import keyed_normals
parsed = []
parse = ll.parse_bitcode
ll.parse_bitcode = lambda data: parsed.append(len(data)) or parse(data)
state = pcg64_state(np.arange(4, dtype=np.uint32))
words = np.empty(5, dtype=np.uint64)
pcg64_fill(state.copy(), words)  # loaded from the cache
z = np.empty((6, 3))
keyed_normals(7, (1,), 0, z)
loaded = len(parsed)
import numba
linked = numba.njit(lambda s, out: pcg64_fill(s, out))  # new code linking the cached function
again = np.empty(5, dtype=np.uint64)
linked(state.copy(), again)
print(json.dumps({"parsed_loading": loaded, "parsed_linking": len(parsed) - loaded,
                  "words": words.tolist(), "again": again.tolist(), "z": z.tolist()}))
"""


def test_cached_functions_load_without_parsing_their_bitcode_until_linked(tmp_path):
    """After the first load of a cached function (numba's way, which writes its symbols
    file), the next process loads it without parsing its LLVM bitcode; new code that calls it
    still links it (its bitcode parsed then), with the same words; a damaged symbols file
    means numba's way again, and is rewritten."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "NUMBA_CACHE_DIR": str(tmp_path)}

    def child():
        done = subprocess.run([sys.executable, "-c", _SYMBOLS], cwd=ROOT, env=env,
                              capture_output=True, text=True, check=True)  # fmt: skip
        import json

        return json.loads(done.stdout.splitlines()[-1])

    compiled = child()  # compiles (nothing to unserialize)
    first = child()  # loads numba's way, writes the symbols files
    files = list(tmp_path.rglob(f"{loading.SYMBOLS_PREFIX}*"))
    assert files and all(loading._read_symbols(path) for path in files)
    warm = child()
    assert warm["parsed_loading"] < first["parsed_loading"]
    assert warm["parsed_loading"] <= 1  # numba's runtime module at most
    assert warm["parsed_linking"] >= 1  # the lazily kept bitcode, parsed to link it
    for key in ("words", "again", "z"):
        assert warm[key] == first[key] == compiled[key]
    assert warm["words"] == warm["again"]
    for path in files:  # damaged: a flipped bit in the names
        data = bytearray(path.read_bytes())
        data[-1] ^= 1
        path.write_bytes(bytes(data))
        assert loading._read_symbols(path) is None
    damaged = child()
    assert damaged["parsed_loading"] == first["parsed_loading"]
    assert damaged["z"] == first["z"]
    assert all(loading._read_symbols(path) for path in files)  # rewritten
    assert child()["parsed_loading"] == warm["parsed_loading"]


def test_the_symbols_are_those_numba_lists_and_a_special_file_is_not_read(tmp_path):
    """The names written are numba's own list for the module (``_load_defined_symbols``);
    a FIFO, a large file or garbage at a symbols file's path reads as missing."""
    import llvmlite.binding as ll
    from numba.core import codegen

    from ffopt.simulation.streams import pcg64_fill

    pcg64_fill(np.zeros(4, dtype=np.uint64), np.empty(1, dtype=np.uint64))  # loaded or compiled
    library = next(iter(pcg64_fill.overloads.values())).library
    module = ll.parse_bitcode(library._get_module_for_linking().as_bitcode())
    engine = type("Engine", (), {"_defined_symbols": set()})()
    codegen.JitEngine._load_defined_symbols(engine, module)
    assert loading.defined_symbols(module) == engine._defined_symbols != set()
    path = tmp_path / f"{loading.SYMBOLS_PREFIX}test"
    loading._write_symbols(path, engine._defined_symbols)
    assert loading._read_symbols(path) == engine._defined_symbols
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    assert loading._read_symbols(fifo) is None
    big = tmp_path / "big"
    big.write_bytes(loading._SYMBOLS_HEADER + bytes(loading._SYMBOLS_MAX_BYTES))
    assert loading._read_symbols(big) is None
    for garbage in (b"", loading._SYMBOLS_HEADER, b"x" * 80):
        big.write_bytes(garbage)
        assert loading._read_symbols(big) is None


_FIRST_USE = """
import json
import ffopt, ffopt.estimators
from ffopt.estimators import batch_iv, rls
from ffopt.kernel.loading import _CacheOnFirstUse
declared = isinstance(batch_iv.iv_solve._cache, _CacheOnFirstUse)
unmade = batch_iv.iv_solve._cache._made is None
run = ffopt.simulate("configs/paper.yaml", {"tasks": 2})
(driver,) = rls.drive_rls._compiled.values()
print(json.dumps({"declared": declared, "unmade": unmade,
                  "still_unmade": batch_iv.iv_solve._cache._made is None,
                  "made": type(driver._cache._made).__name__,
                  "hits": sum(driver.stats.cache_hits.values()),
                  "misses": sum(driver.stats.cache_misses.values()),
                  "theta": run.tasks.theta.tolist()}))
"""


def test_a_compiled_functions_cache_is_set_up_when_first_used_and_then_numbas(tmp_path):
    """ffopt's compiled functions are declared with a stand-in for numba's cache, which an
    unused one keeps (no cache folder looked up, no temporary file written); the driver a run
    calls gets numba's own ``FunctionCache`` and loads from it in a second process, with the
    same numbers."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "NUMBA_CACHE_DIR": str(tmp_path)}

    def child():
        done = subprocess.run([sys.executable, "-c", _FIRST_USE], cwd=ROOT, env=env,
                              capture_output=True, text=True, check=True)  # fmt: skip
        import json

        return json.loads(done.stdout.splitlines()[-1])

    first, second = child(), child()
    assert first["declared"] and first["unmade"] and first["still_unmade"]
    assert first["made"] == second["made"] == "FunctionCache"
    assert first["misses"] >= 1 and second["hits"] >= 1 and second["misses"] == 0
    assert first["theta"] == second["theta"]
