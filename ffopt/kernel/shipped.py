"""Machine code shipped in the wheel, so that a first run after ``pip install`` loads instead
of compiling.

numba compiles every driver on first use (the online RLS driver alone takes 4.5-5 s) and caches
the machine code on disk, keyed by the signature, the function's bytecode, the source file's
content and the CPU (LLVM's target triple, CPU name and feature string).  A wheel built with
``make wheel`` carries such cache entries for the shipped examples, compiled for
:data:`TARGET_CPU` (x86-64 with AVX2 and FMA, the level the lanes are vectorised for) rather
than for the build machine, in ``ffopt/_precompiled/`` with a manifest of what they were built
from.

:func:`seed_numba_cache` (run once per process, before the first compiled function is called)
copies them into the cache numba uses for each module, relabelled with this machine's CPU
key, when everything they depend on matches: the same numba, llvmlite and Python, the same
compiled sources (one digest, :func:`ffopt.kernel.sources.sources_digest`), the same target
triple, and a CPU that has every feature of :data:`TARGET_CPU`.  Code built for a subset of
the machine's features runs on it unchanged; the arithmetic is the same (numba does not
contract or reorder floating-point operations without ``fastmath``), so results are
bit-identical to code compiled here (tested).  An entry numba already has for this machine is
never replaced; where anything does not match, nothing is copied and numba compiles as it
would without a wheel.  :func:`build` writes the folder and :func:`wheel` builds the wheel
with it from a copy of the project (``python -m ffopt.kernel.shipped build|wheel``).
"""

from __future__ import annotations

import json
import os
import pickle
import sys
from pathlib import Path

from ffopt.kernel.environment import numba_cache_locator
from ffopt.kernel.sources import PACKAGE, sources_digest

SHIPPED = PACKAGE / "_precompiled"
MANIFEST = "manifest.json"
#: LLVM's CPU name the shipped code is compiled for (x86-64-v3: AVX2, FMA, BMI2, ...).
TARGET_CPU = "x86-64-v3"
#: The features :data:`TARGET_CPU` implies; a machine must have each to run the code.
TARGET_FEATURES = ("cmov", "cx8", "fxsr", "mmx", "sse", "sse2", "cx16", "popcnt", "sahf",
                   "sse3", "sse4.1", "sse4.2", "ssse3", "avx", "avx2", "bmi", "bmi2", "f16c",
                   "fma", "lzcnt", "movbe", "xsave")  # fmt: skip


def _versions() -> dict[str, str]:
    """What the cache entries depend on besides the sources and the CPU."""
    import llvmlite
    import numba

    return {
        "numba": numba.__version__,
        "llvmlite": llvmlite.__version__,
        "python": f"{sys.version_info[0]}.{sys.version_info[1]}{getattr(sys, 'abiflags', '')}",
    }


def _host_key() -> tuple:
    """numba's CPU key of this process (triple, CPU name, feature string)."""
    from numba.core.registry import cpu_target

    return cpu_target.target_context.codegen().magic_tuple()


def runs_here(manifest: dict, host: tuple) -> bool:
    """Whether code described by ``manifest`` runs on a machine with numba key ``host``: the
    same triple, and either the very CPU key the code was built with or every feature of
    :data:`TARGET_CPU`."""
    triple, cpu, features = host
    if triple != manifest.get("triple"):
        return False
    if (cpu, features) == (manifest.get("cpu"), manifest.get("features")):
        return True
    have = {f[1:] for f in str(features).split(",") if f.startswith("+")}
    return set(TARGET_FEATURES) <= have


def _read_index(path: Path) -> tuple[str, object, dict]:
    """numba's index file: (numba version, source stamp, {key: data file name})."""
    with open(path, "rb") as f:
        version = pickle.load(f)
        stamp, overloads = pickle.loads(f.read())
    return version, stamp, overloads


def _seed_index(index: Path, locator, host: tuple) -> int:
    """Copy the entries of one shipped index into the cache of numba's ``locator`` (that of
    the index's source file), keyed for ``host``; returns how many were added."""
    from numba.core.caching import IndexDataCacheFile

    version, stamp, overloads = _read_index(index)
    local = locator.get_source_stamp()
    if stamp != local:
        # an older numba (0.59 here) stamps a source by (mtime, size), which installing
        # changes; its content is the shipped one (the manifest's digest of every compiled
        # source matched), so the entry is relabelled with this file's stamp.  A stamp that
        # hashes the content (numba since) must match as it is.
        if not (isinstance(stamp, tuple) and isinstance(local, tuple) and stamp[1:] == local[1:]):
            return 0
    target = IndexDataCacheFile(locator.get_cache_path(), index.name[: -len(".nbi")], local)
    if version != target._version:
        return 0
    present = target._load_index()  # {} where absent, stale or of another numba
    added = 0
    for (sig, _, code), name in overloads.items():
        key = (sig, host, code)
        if key in present:
            continue  # numba's own entry for this machine (or an earlier seeding) stays
        used = set(present.values())
        number = 1
        while target._data_name(number) in used:
            number += 1
        data_name = target._data_name(number)
        with target._open_for_write(target._data_path(data_name)) as out:
            out.write((index.parent / name).read_bytes())
        present[key] = data_name
        target._save_index(present)  # after its data: an index never names a missing file
        added += 1
    return added


def _written_since(index: Path, cache: Path) -> bool:
    """Whether numba's index of the same name in ``cache`` was written after the shipped one
    (by an earlier seeding, or by numba compiling with these sources): nothing to do then,
    which spares every later process the unpickling (a few stats instead of 10 ms)."""
    try:
        return (cache / index.name).stat().st_mtime >= index.stat().st_mtime
    except OSError:
        return False


def seed_numba_cache(digest: str, shipped: Path = SHIPPED) -> int:
    """Copy the shipped machine code into numba's cache where it applies (module docstring);
    returns the number of entries added (0 where there is nothing to add or it does not
    apply).  Never raises: a failure only means numba compiles."""
    try:
        manifest = json.loads((shipped / MANIFEST).read_text())
    except (OSError, ValueError):
        return 0
    try:
        if manifest.get("sources") != digest or manifest.get("versions") != _versions():
            return 0
        host = _host_key()
        if not runs_here(manifest, host):
            return 0
        by_source: dict[Path, list[Path]] = {}
        for index in sorted(shipped.rglob("*.nbi")):
            folder = index.parent.relative_to(shipped)
            source = PACKAGE / folder / f"{index.name.split('.', 1)[0]}.py"
            by_source.setdefault(source, []).append(index)
        added = 0
        for source, indexes in by_source.items():
            locator = numba_cache_locator(source) if source.exists() else None
            if locator is None:
                continue
            cache = Path(locator.get_cache_path())
            for index in indexes:
                if _written_since(index, cache):
                    continue
                try:
                    added += _seed_index(index, locator, host)
                except Exception:  # a damaged file: that function is compiled, not the rest
                    continue
        return added
    except Exception:  # any surprise in numba's internals: compile instead
        return 0


# --- building the folder (make wheel) ---------------------------------------------------------


def _run(cmd: list[str], **kwargs) -> None:
    """``cmd``, its error output in the exception where it fails."""
    import subprocess

    done = subprocess.run(cmd, capture_output=True, text=True, **kwargs)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr[-3000:]}")


#: Runs besides the examples': the output-error estimators, which the examples reach only
#: through an override (``make paper`` sweeps batch output error so).
EXTRA_RUNS = (("paper_iv_sweep", "estimator.method=oe"), ("paper", "estimator.method=oe"))
#: Sweeps besides the examples': the one ``make paper`` runs through an override.
EXTRA_SWEEPS = (("paper_iv_sweep", "estimator.method=oe"),)


def _commands(examples: list[str], folder: Path) -> list[list[str]]:
    """What :func:`build` runs to compile: every example's run (and :data:`EXTRA_RUNS` where
    their examples are among them), and a sweep of every example (and :data:`EXTRA_SWEEPS`)
    with as many realizations as make a driver leave ``e_fb`` unstored
    (:data:`~ffopt.kernel.plant.UNKEPT_LANES`: the form of every sweep with that many or more;
    fewer take the run's), which also compiles the keyed noise of many realizations side by
    side."""
    from ffopt.kernel.plant import UNKEPT_LANES

    ffopt = [sys.executable, "-m", "ffopt"]
    plain = [(name, ()) for name in examples]
    runs = plain + [(name, ("--set", change)) for name, change in EXTRA_RUNS if name in examples]
    sweeps = plain + [(name, ("--set", change)) for name, change in EXTRA_SWEEPS
                      if name in examples]  # fmt: skip
    return [
        *([*ffopt, "run", str(PACKAGE / "examples" / f"{name}.yaml"), "-q", "--force",
           "-o", str(folder / f"run{i}.h5"), *more] for i, (name, more) in enumerate(runs)),
        *([*ffopt, "sweep", "noise", str(PACKAGE / "examples" / f"{name}.yaml"),
           "--levels", "1e-14", "--realizations", str(UNKEPT_LANES), "--jobs", "1", "-q",
           "--force", "-o", str(folder / f"sweep{i}.h5"), *more]
          for i, (name, more) in enumerate(sweeps)),
    ]  # fmt: skip


def collect(cache: Path, out: Path, digest: str) -> int:
    """Copy the entries numba wrote under ``cache`` (a ``NUMBA_CACHE_DIR``) for ffopt's
    modules into ``out/<module folder>/``, with the manifest; returns the number of indexes."""
    import shutil

    from numba.core import caching

    # (numba 0.59 names it with a leading underscore)
    locator = (
        getattr(caching, "UserProvidedCacheLocator", None) or caching._UserProvidedCacheLocator
    )
    if out.exists():
        shutil.rmtree(out)
    count = 0
    host = None
    for folder in sorted({p.parent for p in PACKAGE.rglob("*.py")}):
        sub = locator.get_suitable_cache_subpath(str(folder / "x.py"))
        for index in sorted((cache / sub).glob("*.nbi")):
            _, _, overloads = _read_index(index)
            target = out / folder.relative_to(PACKAGE)
            target.mkdir(parents=True, exist_ok=True)
            shutil.copy2(index, target / index.name)
            for (_, key, _), name in overloads.items():
                host = key
                shutil.copy2(index.parent / name, target / name)
            count += 1
    if host is None or host[1] != TARGET_CPU:
        raise RuntimeError(f"{cache}: no cache entries compiled for {TARGET_CPU}")
    manifest = {"sources": digest, "versions": _versions(), "triple": host[0],
                "cpu": host[1], "features": host[2]}  # fmt: skip
    (out / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n")
    return count


def build(examples: list[str], out: Path = SHIPPED) -> int:
    """Compile what the shipped ``examples`` need for :data:`TARGET_CPU` (in child processes
    with a fresh numba cache) and :func:`collect` it into ``out``."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(tmp) / "cache"
        env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), NUMBA_CPU_NAME=TARGET_CPU,
                   NUMBA_CPU_FEATURES="", PYTHONPATH=str(PACKAGE.parent))  # fmt: skip
        for cmd in _commands(examples, Path(tmp)):
            _run(cmd, env=env, cwd=tmp)
        return collect(cache, out, sources_digest())


#: What a wheel is built from, besides the package.
PROJECT_FILES = ("pyproject.toml", "README.md", "LICENSE")


def wheel(dist: Path, examples: list[str]) -> Path:
    """Build ffopt's wheel into ``dist`` with machine code for ``examples``: the project
    copied to a temporary folder (this checkout is left as it is), :func:`build` run there
    with that copy's sources, then ``pip wheel``; returns the wheel's path."""
    import shutil
    import tempfile

    root = PACKAGE.parent
    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp) / "ffopt-src"
        skip = shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc", "_precompiled")
        shutil.copytree(PACKAGE, copy / "ffopt", ignore=skip, symlinks=False)
        for name in PROJECT_FILES:
            shutil.copy2(root / name, copy / name)
        env = dict(os.environ, PYTHONPATH=str(copy))
        _run([sys.executable, "-m", "ffopt.kernel.shipped", "build", *examples], env=env, cwd=copy)
        built = Path(tmp) / "dist"
        _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(built),
              str(copy)])  # fmt: skip
        (made,) = built.glob("ffopt-*.whl")
        dist.mkdir(parents=True, exist_ok=True)
        return Path(shutil.move(made, dist / made.name))


def main(argv: list[str] | None = None) -> None:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m ffopt.kernel.shipped")
    commands = parser.add_subparsers(dest="command", required=True)
    for name, text in (("build", build.__doc__), ("wheel", wheel.__doc__)):
        sub = commands.add_parser(name, description=text)
        sub.add_argument("examples", nargs="*", help="shipped examples (default: all)")
        if name == "wheel":
            sub.add_argument("--dist", type=Path, default=Path("dist"))
    args = parser.parse_args(argv)
    examples = args.examples or sorted(p.stem for p in (PACKAGE / "examples").glob("*.yaml"))
    if args.command == "build":
        count = build(examples)
        print(f"{SHIPPED}: {count} compiled functions for {TARGET_CPU} ({', '.join(examples)})")
    else:
        print(wheel(args.dist, examples))


if __name__ == "__main__":
    main()
