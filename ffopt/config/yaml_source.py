"""YAML in: a loader that reads ``1e-13`` as a float, and a map from dotted paths to lines.

The parser is libyaml's where PyYAML was built with it (a config parses in 2 ms instead of 10),
else PyYAML's own; both give the same data and lines.
"""

from __future__ import annotations

import re
from typing import Any

import yaml


class _Loader(getattr(yaml, "CSafeLoader", yaml.SafeLoader)):  # libyaml's parser where built
    """SafeLoader that also reads ``1e-13`` (no dot) as a float, as users write it."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+][0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


#: Bounds on a config document: a config is a page of YAML, not a data file.
MAX_BYTES = 1 << 20
MAX_ALIASES = 20  # expansion at most ~e^(20/e) ~ 1600-fold
MAX_DEPTH = 50


class ConfigTooLarge(ValueError):
    """The document exceeds one of the bounds (message says which)."""


def parse_yaml(text: str) -> Any:
    """Plain data from YAML text (for values of ``--set`` and stored configs)."""
    return parse_document(text)[0]


def parse_document(text: str) -> tuple[Any, dict[tuple, int]]:
    """Data and the map from dotted paths to 1-based lines, from one parse.

    Refuses (:class:`ConfigTooLarge`) documents over :data:`MAX_BYTES`, with more than
    :data:`MAX_ALIASES` aliases (an alias bomb expands exponentially), or nested deeper than
    :data:`MAX_DEPTH`; duplicate keys in a mapping are refused with both lines.
    """
    if len(text) > MAX_BYTES:
        raise ConfigTooLarge(f"larger than {MAX_BYTES // 1024} KiB; a config is a page of YAML")
    aliases = depth = 0
    too_deep = f"nested deeper than {MAX_DEPTH} levels"
    try:
        for event in yaml.parse(text, Loader=_Loader):  # iterative: checks before composing
            if isinstance(event, yaml.AliasEvent):
                aliases += 1
                if aliases > MAX_ALIASES:
                    raise ConfigTooLarge(f"more than {MAX_ALIASES} aliases: refusing to expand "
                                         "them")  # fmt: skip
            elif isinstance(event, yaml.CollectionStartEvent):
                depth += 1
                if depth > MAX_DEPTH:
                    raise ConfigTooLarge(too_deep)
            elif isinstance(event, yaml.CollectionEndEvent):
                depth -= 1
    except yaml.MarkedYAMLError as exc:  # libyaml's scanner, reading ahead, meets its own limit
        if "nesting depth" in str(exc.problem):
            raise ConfigTooLarge(too_deep) from None
        raise
    loader = _Loader(text)
    try:
        root = loader.get_single_node()
        lines: dict[tuple, int] = {}
        if root is not None:
            _walk(root, (), lines, set())
            data = loader.construct_document(root)
        else:
            data = None
    finally:
        loader.dispose()
    return data, lines


def _walk(node, path: tuple, lines: dict, seen: set) -> None:
    if len(path) > MAX_DEPTH:
        raise ConfigTooLarge(f"nested deeper than {MAX_DEPTH} levels")
    lines.setdefault(path, node.start_mark.line + 1)
    if id(node) in seen:  # an alias: its lines are those of the anchor, walked once
        return
    seen.add(id(node))
    if isinstance(node, yaml.MappingNode):
        first: dict = {}
        for key, value in node.value:
            if not isinstance(key, yaml.ScalarNode):  # `? [a, b]`: a list or mapping as a key
                kind = "list" if isinstance(key, yaml.SequenceNode) else "mapping"
                raise yaml.MarkedYAMLError(
                    problem=f"a key must be a name, not a {kind}", problem_mark=key.start_mark
                )
            name = key.value
            if name in first:
                raise yaml.MarkedYAMLError(
                    problem=f"duplicate key {name!r} (first on line {first[name]})",
                    problem_mark=key.start_mark,
                )
            first[name] = key.start_mark.line + 1
            lines[(*path, name)] = key.start_mark.line + 1
            _walk(value, (*path, name), lines, seen)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _walk(item, (*path, i), lines, seen)


def line_map(text: str) -> dict[tuple, int]:
    """Map each dotted path of the document to its 1-based line."""
    return parse_document(text)[1]


def format_yaml(data: dict) -> str:
    return yaml.safe_dump(data, sort_keys=False)
