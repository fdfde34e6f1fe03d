"""Machine code shipped in a wheel (ffopt/kernel/shipped.py): copied into numba's cache only
where it runs and matches, loaded instead of compiled, and never replacing numba's own."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

from ffopt.kernel import shipped
from ffopt.kernel.sources import sources_digest
from tests.conftest import ROOT

V3 = {"triple": "x86_64-unknown-linux-gnu", "cpu": shipped.TARGET_CPU, "features": ""}
ALL = ",".join(f"+{f}" for f in shipped.TARGET_FEATURES)

#: A child that makes 64 normals with the one-lane noise path (lane_normals with its inlined
#: slow draw, and the stream state: small functions, about a second to compile) and prints
#: their bytes' hash.
NOISE = """
import hashlib, sys
from ffopt.simulation.noise import noise_signal
print(hashlib.sha256(noise_signal(1.0, 64, seed=5).tobytes()).hexdigest())
"""
#: A child that seeds numba's cache from the folder in argv[1] and prints the count.
SEED = """
import sys
from pathlib import Path
from ffopt.kernel.sources import sources_digest
from ffopt.kernel.shipped import seed_numba_cache
print(seed_numba_cache(sources_digest(), Path(sys.argv[1])))
"""


def test_the_code_runs_only_on_a_machine_with_every_feature_of_its_target():
    host = ("x86_64-unknown-linux-gnu", "znver3", ALL + ",+sha,-avx512f")
    assert shipped.runs_here(V3, host)
    assert not shipped.runs_here(V3, (host[0], host[1], host[2].replace("+avx2", "-avx2")))
    assert not shipped.runs_here(V3, (host[0], host[1], host[2].replace("+fma,", "")))
    assert not shipped.runs_here(V3, ("aarch64-unknown-linux-gnu", "neoverse-v1", ALL))
    assert shipped.runs_here(V3, (V3["triple"], V3["cpu"], ""))  # the very key it was built with


def test_nothing_is_copied_where_the_manifest_does_not_match(tmp_path):
    digest = sources_digest()
    assert shipped.seed_numba_cache(digest, tmp_path / "absent") == 0
    (tmp_path / shipped.MANIFEST).write_text("{ not json")
    assert shipped.seed_numba_cache(digest, tmp_path) == 0
    versions = shipped._versions()
    for manifest in (
        {**V3, "sources": "0" * 64, "versions": versions},  # other sources
        {**V3, "sources": digest, "versions": {**versions, "numba": "0.1"}},  # another numba
        {**V3, "sources": digest, "versions": versions, "triple": "riscv64-unknown-linux-gnu"},
    ):
        (tmp_path / shipped.MANIFEST).write_text(json.dumps(manifest))
        assert shipped.seed_numba_cache(digest, tmp_path) == 0


def _child(code: str, cache: Path, *args: str, **env: str) -> str:
    done = subprocess.run([sys.executable, "-c", code, *args], cwd=ROOT, check=True,
                          capture_output=True, text=True, timeout=600,
                          env=dict(os.environ, NUMBA_CACHE_DIR=str(cache),
                                   PYTHONPATH=str(ROOT), **env))  # fmt: skip
    return done.stdout


def test_shipped_code_is_loaded_not_compiled_and_gives_the_same_numbers(tmp_path):
    """Compiled for the generic target in one cache, collected, seeded into an empty cache:
    the next process loads every function (numba's cache log: loaded, nothing saved) and its
    normals are bit for bit those of code compiled for this machine."""
    built, folder = tmp_path / "built", tmp_path / "shipped"
    generic = _child(NOISE, built, NUMBA_CPU_NAME=shipped.TARGET_CPU, NUMBA_CPU_FEATURES="")
    assert shipped.collect(built, folder, sources_digest()) >= 3
    manifest = json.loads((folder / shipped.MANIFEST).read_text())
    assert manifest["cpu"] == shipped.TARGET_CPU and manifest["sources"] == sources_digest()
    assert list((folder / "simulation").glob("noise.lane_normals-*.nbi"))

    fresh = tmp_path / "fresh"
    seeded = int(_child(SEED, fresh, str(folder)))
    assert seeded >= 3
    log = _child(NOISE, fresh, NUMBA_DEBUG_CACHE="1")
    assert "data loaded" in log and "data saved" not in log, log
    assert log.strip().splitlines()[-1] == generic.strip()
    assert int(_child(SEED, fresh, str(folder))) == 0  # once is enough

    damaged = tmp_path / "damaged"  # one index garbled: only that function is not copied
    shutil.copytree(folder, damaged)
    (garbled,) = (damaged / "simulation").glob("streams.pcg64_state-*.nbi")
    garbled.write_bytes(b"not a pickle")
    assert int(_child(SEED, tmp_path / "partly", str(damaged))) == seeded - 1
    assert _child(NOISE, tmp_path / "partly").strip() == generic.strip()

    native = tmp_path / "native"  # compiled here first: numba's own entries stay
    assert _child(NOISE, native).strip() == generic.strip()
    before = {p.name: p.read_bytes() for p in native.rglob("*.nb[ic]")}
    assert int(_child(SEED, native, str(folder))) == 0
    assert {p.name: p.read_bytes() for p in native.rglob("*.nb[ic]")} == before
