"""The config's ``estimator`` and ``instrument`` models, generated from the core's registries.

Every setting is declared once, as a field of the core's frozen dataclass
(:func:`ffopt.fields.setting`: type, default, description, bounds); here the registries
:data:`ffopt.estimators.ESTIMATORS` and :data:`ffopt.instruments.INSTRUMENTS` become pydantic
models:

* one instrument model per instrument kind (``kind`` its tag), a union on ``kind``;
* one estimator model per *mode* (``none``, ``batch``, ``online``): ``method`` chooses among
  the mode's estimators (the first registered is the default), and the model holds the union
  of their settings, each once, in order of first appearance.  A setting given that the
  chosen method does not take is a problem naming the methods that do; an IV method with no
  instrument gets the default one written out, so that the resolved config says what ran.

Adding an estimator or an instrument is its core module and a line in its registry: nothing
here changes.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Annotated, Any, ClassVar, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, StrictBool, StrictInt, model_validator

from ffopt.estimators import ESTIMATORS, registry_version
from ffopt.instruments import INSTRUMENTS, Instrument

Problems = list[tuple[tuple, str]]


class _Generated(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    #: the core class (or, for an estimator mode, the classes) this model was made from
    core_classes: ClassVar[tuple[type, ...]] = ()

    def problems(self, context=None) -> Problems:
        return []


def _annotation(tp: Any, bounds: dict) -> Any:
    """The pydantic type of a core field's type: finite floats, strict ints and bools, words
    as they are; ``X | None`` optional; an instrument is the instrument union."""
    if tp is Instrument:
        return instrument_union()
    if tp is bool:
        return StrictBool
    if tp is float:
        return Annotated[float, Field(allow_inf_nan=False, **bounds)]
    if tp is int:
        return Annotated[StrictInt, Field(**bounds)]
    origin = typing.get_origin(tp)
    if origin is Literal or tp is str:
        return tp
    if origin in (Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return _annotation(args[0], bounds) | None
    raise TypeError(f"no config type for a setting of type {tp!r}")


def _fields(cls: type) -> list[tuple[dataclasses.Field, Any]]:
    hints = typing.get_type_hints(cls)
    return [(f, hints[f.name]) for f in dataclasses.fields(cls)]


def _default(field: dataclasses.Field) -> Any:
    if field.default_factory is not dataclasses.MISSING:
        return None  # a factory (the default instrument) is written out by the model
    return ... if field.default is dataclasses.MISSING else field.default


def _pydantic_field(field: dataclasses.Field, tp: Any) -> tuple[Any, Any]:
    meta = field.metadata
    annotation = _annotation(tp, dict(meta.get("bounds", {})))
    default = _default(field)
    if default is None and tp is Instrument:
        annotation = annotation | None
    return annotation, Field(default, description=meta.get("description"))


def _core_value(value: Any) -> Any:
    return value.to_core() if isinstance(value, _Generated) else value


# ---------------------------------------------------------------- instruments
class _InstrumentModel(_Generated):
    def to_core(self):
        (cls,) = self.core_classes
        return cls(**{f.name: getattr(self, f.name) for f in dataclasses.fields(cls)})


def _instrument_model(cls: type) -> type:
    fields: dict[str, Any] = {"kind": (Literal[cls.kind], ...)}
    fields.update({f.name: _pydantic_field(f, tp) for f, tp in _fields(cls)})
    doc = (cls.__doc__ or "").strip().splitlines()
    model = _create(f"{cls.__name__}Config", _InstrumentModel, fields, doc[0] if doc else None)
    model.core_classes = (cls,)
    return model


def instrument_config(instrument) -> dict:
    """An instrument as config data (``kind`` and its settings)."""
    return {"kind": instrument.kind, **dataclasses.asdict(instrument)}


# ---------------------------------------------------------------- estimators
class _EstimatorModel(_Generated):
    """One mode's model: ``method`` picks the core class among :attr:`core_classes`."""

    def core_class(self) -> type:
        method = getattr(self, "method", None)
        return next(c for c in self.core_classes if c.method == method)

    @model_validator(mode="before")
    @classmethod
    def _default_instrument(cls, data):
        """A method that takes an instrument and has none gets its default, written out."""
        if not isinstance(data, dict) or data.get("instrument") is not None:
            return data
        method = data.get("method", cls.model_fields["method"].default
                          if "method" in cls.model_fields else None)  # fmt: skip
        chosen = [c for c in cls.core_classes if c.method == method]
        for field, tp in _fields(chosen[0]) if chosen else []:
            if tp is Instrument:
                return {**data, "instrument": instrument_config(field.default_factory())}
        return data

    def problems(self, context=None) -> Problems:
        chosen = self.core_class()
        own = {f.name for f in dataclasses.fields(chosen)}
        out: Problems = []
        for name, info in type(self).model_fields.items():
            if name in ("mode", "method") or name in own:
                continue
            if getattr(self, name) != info.default:
                takers = [c.method for c in self.core_classes
                          if name in {f.name for f in dataclasses.fields(c)}]  # fmt: skip
                out.append(((name,), f"is only used with method {' or '.join(takers)}: remove "
                            f"it or set method: {takers[0]}"))  # fmt: skip
        return out

    def to_core(self):
        cls = self.core_class()
        return cls(**{f.name: _core_value(getattr(self, f.name)) for f in dataclasses.fields(cls)})


def _mode_model(mode: str, classes: list[type]) -> type:
    fields: dict[str, Any] = {}
    methods = [c.method for c in classes if c.method is not None]
    if methods:
        fields["method"] = (Literal[tuple(methods)],
                            Field(methods[0], description=" or ".join(
                                f"{c.method}: {c.label}" for c in classes)))  # fmt: skip
    declared: dict[str, tuple] = {}
    for cls in classes:
        for field, tp in _fields(cls):
            declared.setdefault(field.name, _pydantic_field(field, tp))
    if "instrument" in declared:  # before the mode, as the config has always been written
        fields["instrument"] = declared.pop("instrument")
    fields["mode"] = (Literal[mode], ...)
    fields.update(declared)
    doc = (classes[0].__doc__ or "").strip().splitlines()
    model = _create(f"{mode.capitalize()}EstimatorConfig", _EstimatorModel, fields,
                    doc[0] if doc else None)  # fmt: skip
    model.core_classes = tuple(classes)
    return model


def _create(name: str, base: type, fields: dict, doc: str | None) -> type:
    from pydantic import create_model

    return create_model(name, __base__=base, __doc__=doc, **fields)


_CACHE: dict[str, tuple] = {}


def instrument_union() -> Any:
    """The ``instrument`` union, on ``kind``."""
    if "instrument" not in _CACHE:
        models = tuple(_instrument_model(cls) for cls in INSTRUMENTS)
        _CACHE["instrument"] = (None, Annotated[Union[models], Field(discriminator="kind")])  # noqa: UP007
    return _CACHE["instrument"][1]


def estimator_union() -> Any:
    """The ``estimator`` union, on ``mode``, for the estimators registered now."""
    version = registry_version()
    cached = _CACHE.get("estimator")
    if cached is None or cached[0] != version:
        modes: dict[str, list[type]] = {}
        for cls in ESTIMATORS:
            modes.setdefault(cls.mode, []).append(cls)
        models = tuple(_mode_model(mode, classes) for mode, classes in modes.items())
        union = Annotated[Union[models], Field(discriminator="mode")]  # noqa: UP007
        _CACHE["estimator"] = (version, union)
    return _CACHE["estimator"][1]
