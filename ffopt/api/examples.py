"""Example configs shipped with ffopt (``ffopt/examples/*.yaml``, the repository's
``configs/``): the paper's case study and its variants, each a commented YAML file."""

from __future__ import annotations

import difflib
import re
from importlib import resources
from pathlib import Path

from ffopt.errors import InputError


def _folder():
    return resources.files("ffopt") / "examples"


def examples() -> dict[str, str]:
    """``{name: one line}`` for every shipped example, sorted by name (the line is the first
    sentence of the file's opening comment)."""
    out = {}
    for item in sorted(_folder().iterdir(), key=lambda p: p.name):
        if item.name.endswith(".yaml"):
            out[item.name[: -len(".yaml")]] = _summary(item.read_text(encoding="utf-8"))
    return out


def _summary(text: str) -> str:
    comment = []
    for line in text.splitlines():
        if not line.startswith("#"):
            break
        comment.append(line.lstrip("#").strip())
    words = "\n".join(comment)
    sentence = " ".join(_SENTENCE_END.split(words, maxsplit=1)[0].split()).rstrip(".")
    return sentence if len(sentence) <= 100 else sentence[:97].rstrip() + "..."


#: A full stop that ends a sentence: at the end of a comment line, or before a capital, but not
#: that of "eq." or "Figs." (the paper's references).
_SENTENCE_END = re.compile(
    r"(?<!\beq)(?<!\beqs)(?<!\bFig)(?<!\bFigs)(?<!\bSec)\.(?:\n|\s+(?=[A-Z]))"
)


def example_text(name: str) -> str:
    """The commented YAML of example ``name``; :class:`InputError` naming the examples that
    exist for an unknown one."""
    known = examples()
    if name not in known:
        close = difflib.get_close_matches(name, list(known), n=3, cutoff=0.6)
        hint = f"; did you mean {' or '.join(close)}?" if close else ""
        raise InputError(f"example {name!r}: no such example{hint} (ffopt example lists "
                         f"them: {', '.join(known)})")  # fmt: skip
    return (_folder() / f"{name}.yaml").read_text(encoding="utf-8")


def example(name: str) -> Path:
    """The path of example ``name``, to load or run as it is (``ffopt.simulate(
    ffopt.example("paper"))``); :func:`example_text` for its text.

    >>> import ffopt
    >>> ffopt.example("paper").name
    'paper.yaml'
    >>> "paper" in ffopt.examples()
    True
    """
    example_text(name)  # unknown names are refused with the list
    return Path(str(_folder() / f"{name}.yaml"))
