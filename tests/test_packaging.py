"""From `pip install`: the wheel carries the examples and the licence, and a user in an empty
folder can list, write and run an example and run the doctests, with no repository around."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ffopt.cli import app
from tests.conftest import ROOT

runner = CliRunner()


def test_every_config_of_the_repository_is_a_shipped_example():
    import ffopt

    shipped = ffopt.examples()
    assert set(shipped) == {p.stem for p in (ROOT / "configs").glob("*.yaml")}
    for name, line in shipped.items():
        assert 10 < len(line) <= 100, (name, line)
        assert line.endswith("...") or not line.endswith("."), (name, line)  # a sentence
        assert ffopt.example_text(name) == (ROOT / "configs" / f"{name}.yaml").read_text()


def test_the_example_command_lists_prints_and_writes(tmp_path):
    res = runner.invoke(app, ["example"])
    assert res.exit_code == 0 and "paper_online_iv" in res.output
    assert len(res.output.splitlines()) == len(list((ROOT / "configs").glob("*.yaml")))
    res = runner.invoke(app, ["example", "paper"])
    assert res.exit_code == 0 and res.output == (ROOT / "configs/paper.yaml").read_text()
    out = tmp_path / "my.yaml"
    assert runner.invoke(app, ["example", "paper", "--out", str(out)]).exit_code == 0
    assert out.read_text() == (ROOT / "configs/paper.yaml").read_text()
    out.write_text("# mine\n")
    res = runner.invoke(app, ["example", "paper", "--out", str(out)])
    assert res.exit_code == 2 and "already exists; pass --force" in res.output
    assert out.read_text() == "# mine\n"  # kept
    assert runner.invoke(app, ["example", "paper", "--out", str(out), "--force"]).exit_code == 0
    res = runner.invoke(app, ["example", "papr"])
    assert res.exit_code == 2 and "did you mean paper?" in res.output


def test_run_quiet_still_says_where_the_result_went(tmp_path):
    out = tmp_path / "q.h5"
    res = runner.invoke(app, ["run", str(ROOT / "configs/paper.yaml"), "-q", "--set", "tasks=1",
                              "-o", str(out)])  # fmt: skip
    assert res.exit_code == 0 and res.output.strip() == str(out)


def _build_wheel(folder: Path) -> Path:
    """The wheel as `make wheel` builds it, with the machine code of the paper example."""
    from ffopt.kernel import shipped

    try:
        return shipped.wheel(folder, ["paper"])
    except RuntimeError as exc:
        if "pip" not in str(exc).split("failed")[0]:
            raise
        pytest.skip(f"the wheel could not be built here ({str(exc)[-300:]})")


def _datasets(path: Path) -> dict[str, bytes]:
    """Every dataset of an HDF5 file, as bytes."""
    import h5py

    out: dict[str, bytes] = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda name, obj: out.__setitem__(name, obj[()].tobytes())
                     if isinstance(obj, h5py.Dataset) else None)  # fmt: skip
    return out


def _venv_with_wheel(folder: Path, wheel: Path) -> Path:
    """A new venv in ``folder`` with the wheel installed by pip (its console script
    included); its dependencies from this environment (a ``.pth`` line: no download).
    Returns the venv's site-packages."""
    import sysconfig

    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(folder)], check=True,
                   capture_output=True)  # fmt: skip
    python = folder / "bin" / "python"
    site = Path(subprocess.run([python, "-c", "import sysconfig; print(sysconfig.get_paths()"
                                "['purelib'])"], check=True, capture_output=True,
                               text=True).stdout.strip())  # fmt: skip
    here = dict.fromkeys([sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]])
    (site / "dependencies.pth").write_text("".join(f"{path}\n" for path in here))
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "-q",
                    "--no-deps", str(wheel)], check=True, capture_output=True)  # fmt: skip
    return site


def test_the_wheel_runs_an_example_and_the_doctests_in_an_empty_folder(tmp_path):
    """Installed by pip into a new venv, then made read-only (no ``__pycache__`` can be made
    beside the sources, as in a system site-packages) with a HOME that cannot hold a cache
    either: numba's compiled cache falls back to the temporary folder, with a note, instead
    of "cannot cache function".  ``ffopt example paper --out my.yaml && ffopt run my.yaml``
    in an empty folder, by the venv's console script: the first run loads the machine code
    the wheel carries instead of compiling (numba's cache log: loaded, nothing saved), with
    the numbers of code compiled here."""
    wheel = _build_wheel(tmp_path / "dist")
    names = zipfile.ZipFile(wheel).namelist()
    assert any(n.endswith("dist-info/licenses/LICENSE") for n in names)
    assert "ffopt/_precompiled/manifest.json" in names
    assert any(n.startswith("ffopt/_precompiled/estimators/rls.drive_rls") for n in names)
    assert {f"ffopt/examples/{p.name}" for p in (ROOT / "configs").glob("*.yaml")} <= set(names)
    venv = tmp_path / "venv"
    site = _venv_with_wheel(venv, wheel)
    for cache in list((site / "ffopt").rglob("__pycache__")):  # a file where numba's would go
        shutil.rmtree(cache)
    for package in (site / "ffopt").rglob("__init__.py"):
        (package.parent / "__pycache__").write_text("")
    empty, temporary = tmp_path / "empty", tmp_path / "tmp"
    empty.mkdir()
    temporary.mkdir()
    env = {k: v for k, v in os.environ.items()
           if k not in {"NUMBA_CACHE_DIR", "XDG_CACHE_HOME", "PYTHONPATH"}}  # fmt: skip
    env |= {"HOME": os.devnull, "TMPDIR": str(temporary)}

    def run(program, *args, **more):
        return subprocess.run([str(venv / "bin" / program), *args], cwd=empty, env=env | more,
                              capture_output=True, text=True, timeout=600)  # fmt: skip

    where = run("python", "-c", "import ffopt; print(ffopt.__file__)")
    assert where.stdout.strip().startswith(str(site)), where  # not the repository's
    assert run("ffopt", "example", "paper", "--out", "my.yaml").returncode == 0
    ran = run("ffopt", "run", "my.yaml", "-q", "--set", "tasks=2", "-o", "my.h5",
              NUMBA_DEBUG_CACHE="1")  # fmt: skip
    log = [line for line in ran.stdout.splitlines() if line.startswith("[cache]")]
    assert any("data loaded" in line and "drive_rls" in line for line in log), log
    assert not any("data saved" in line for line in log), log
    assert ran.returncode == 0 and ran.stdout.splitlines()[-1] == "my.h5", ran.stderr
    here = tmp_path / "here.h5"
    res = runner.invoke(app, ["run", str(ROOT / "configs/paper.yaml"), "-q", "--set", "tasks=2",
                              "-o", str(here)])  # fmt: skip
    assert res.exit_code == 0
    assert _datasets(empty / "my.h5") == _datasets(here)
    fallback = temporary / f"ffopt-numba-cache-{os.getuid()}"
    assert (
        f"note: the installation and HOME cannot hold numba's compiled cache; using {fallback}"
        in ran.stderr
    )
    assert list(fallback.rglob("*.nbi"))  # the compiled kernel is cached there
    doctests = run("python", "-m", "pytest", "-q", "-p", "no:cacheprovider",
                   "--doctest-modules", "-o",
                   "doctest_optionflags=NORMALIZE_WHITESPACE ELLIPSIS NUMBER",
                   str(site / "ffopt" / "__init__.py"), str(site / "ffopt" / "api"))  # fmt: skip
    assert doctests.returncode == 0, doctests.stdout[-3000:]
    assert " passed" in doctests.stdout and "failed" not in doctests.stdout
    assert sorted(p.name for p in empty.iterdir()) == ["my.h5", "my.yaml"]  # nothing else left
