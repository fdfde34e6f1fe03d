"""Settings fields declared once: the core's frozen dataclasses carry what the config validates.

A field made with :func:`setting` holds its description and bounds in its metadata; the config
package generates its pydantic models from such dataclasses (estimators and instruments:
:mod:`ffopt.config.estimators`), so that a setting is written in one place, beside the code that
uses it.  Plain Python: no pydantic here.
"""

from __future__ import annotations

import dataclasses
from typing import Any


def setting(default: Any = dataclasses.MISSING, *, description: str, default_factory=None,
            **bounds: float) -> Any:  # fmt: skip
    """A dataclass field with a one-line ``description`` and bounds (``gt``, ``ge``, ``lt``,
    ``le``, as pydantic names them)."""
    metadata = {"description": description, "bounds": bounds}
    if default_factory is not None:
        return dataclasses.field(default_factory=default_factory, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)
