"""The config's root model: one field per part of the experiment, each part's model in its own
module (:mod:`~ffopt.config.systems`, :mod:`~ffopt.config.feedforward`,
:mod:`~ffopt.config.reference`, and :mod:`~ffopt.config.estimators`, generated from the
registries).  Each model maps itself to the core (``to_core``) and reports the problems that
per-field validation cannot express (``problems(context)``, paths relative to itself; the
:class:`~ffopt.config.base.Context` carries what they need of the rest: the sample time).
"""

from __future__ import annotations

from typing import Annotated

from pydantic import Field, StrictInt

from ffopt.config.base import Context, PositiveFloat, Problems, _Model
from ffopt.config.estimators import estimator_union
from ffopt.config.feedforward import FeedforwardConfig
from ffopt.config.reference import ReferenceConfig
from ffopt.config.systems import FeedbackConfig, PlantConfig
from ffopt.simulation.experiment import Experiment


class NoiseConfig(_Model):
    variance: Annotated[float, Field(ge=0, allow_inf_nan=False)] = Field(
        description="sigma_v^2 of white Gaussian noise on y [m^2]"
    )


class Config(_Model):
    """A complete ffopt experiment."""

    name: Annotated[str, Field(min_length=1, max_length=100, pattern=r"^[A-Za-z0-9_.\-]+$")]
    seed: Annotated[StrictInt, Field(ge=0, lt=2**63)] = Field(
        0, description="root seed of the noise streams (SeedSequence(seed)); default 0"
    )
    sample_time: PositiveFloat = Field(description="Ts [s]")
    tasks: Annotated[StrictInt, Field(ge=1, le=10**7)]
    plant: PlantConfig
    feedback: FeedbackConfig
    feedforward: FeedforwardConfig
    reference: ReferenceConfig
    noise: NoiseConfig
    estimator: estimator_union()  # generated from the registry (ffopt.config.estimators)

    def __repr__(self) -> str:
        """One short line (the resolved YAML is ``dump_config(cfg)``, or the notebook view)."""
        est = self.estimator
        method = getattr(est, "method", None)
        return (f"Config(name={self.name!r}, plant={self.plant.kind}, "
                f"estimator={est.mode}{' ' + method if method else ''}, tasks={self.tasks}, "
                f"sample_time={self.sample_time:g}, noise={self.noise.variance:g})")  # fmt: skip

    __str__ = __repr__

    def _repr_html_(self) -> str:
        """A notebook's view: the resolved YAML."""
        from html import escape

        from ffopt.config import dump_config

        return f"<pre>{escape(dump_config(self))}</pre>"

    def problems(self, context: Context | None = None) -> Problems:
        """Every part's problems, each given what it may need of the rest (:class:`Context`)."""
        context = Context(sample_time=self.sample_time, tasks=self.tasks)
        return [((key, *path), message)
                for key in ("plant", "feedback", "feedforward", "reference", "estimator")
                for path, message in getattr(self, key).problems(context)]  # fmt: skip

    def to_core(self) -> Experiment:
        ff = self.feedforward
        return Experiment(
            name=self.name,
            seed=self.seed,
            sample_time=self.sample_time,
            plant=self.plant.to_core(),
            feedback=self.feedback.to_core(),
            basis=ff.basis_functions(),
            shaper=ff.shaper if isinstance(ff.shaper, str) else tuple(ff.shaper),
            theta_init=tuple(ff.theta_init),
            reference=self.reference.to_core(self.tasks),
            noise_variance=self.noise.variance,
            estimator=self.estimator.to_core(),
            plant_changes=self.plant.core_changes(),
        )


def config_model() -> type[Config]:
    """:class:`Config`, or, once an estimator was registered after this module was imported
    (:func:`ffopt.estimators.register`), a subclass whose ``estimator`` union holds it too."""
    from pydantic import create_model

    from ffopt.estimators import registry_version

    version = registry_version()
    if version not in _MODELS:
        _MODELS[version] = create_model("Config", __base__=Config,
                                        estimator=(estimator_union(), ...))  # fmt: skip
    return _MODELS[version]


def _first_models() -> dict:
    from ffopt.estimators import registry_version

    return {registry_version(): Config}


#: the Config model per registry version (``Config`` for the estimators known at import)
_MODELS: dict = _first_models()
