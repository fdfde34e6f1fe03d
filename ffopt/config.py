"""The config: YAML in, validated pydantic models, the core :class:`Experiment` out.

This is the only module that touches pydantic and yaml.  Every problem is reported as one line
``file:line: dotted.path: message`` (``--set dotted.path`` for command-line overrides) and
raised as a single :class:`~ffopt.errors.InputError` (exit status 2).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    WrapValidator,
)

from ffopt.errors import InputError
from ffopt.estimators import BatchLeastSquares, NoEstimator, RecursiveLeastSquares
from ffopt.feedforward.basis import DERIVATIVE_ORDERS, DifferenceBasis, PolynomialBasis
from ffopt.reference import Limits as CoreLimits
from ffopt.reference import Move as CoreMove
from ffopt.reference import PointToPointSequence
from ffopt.simulation.experiment import PLANT_NUMERATOR, Experiment
from ffopt.systems import (
    ContinuousTransferFunction,
    DiscreteTransferFunction,
    NoFeedback,
    RigidBodyMass,
)


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Coefficients = Annotated[list[Annotated[float, Field(allow_inf_nan=False)]], Field(min_length=1)]
Discretization = Literal["zoh", "tustin"]


# ---------------------------------------------------------------- plant and feedback
class MassPlant(_Model):
    """Rigid body ``1/(m s^2)``, sampled ZOH-exactly (eq. 37)."""

    kind: Literal["mass"]
    mass: PositiveFloat = Field(description="mass m [kg]")


class TransferFunctionPlant(_Model):
    """Continuous ``num(s)/den(s)``, descending powers of s."""

    kind: Literal["transfer_function"]
    num: Coefficients
    den: Coefficients
    discretization: Discretization = "zoh"


class DiscretePlant(_Model):
    """Discrete ``num/den`` in powers of q^-1 (must be strictly proper: num[0] == 0)."""

    kind: Literal["discrete"]
    num: Coefficients
    den: Coefficients


class TransferFunctionFeedback(_Model):
    """Continuous controller ``num(s)/den(s)``, e.g. eq. (38)."""

    kind: Literal["transfer_function"]
    num: Coefficients
    den: Coefficients
    discretization: Discretization = "tustin"


class DiscreteFeedback(_Model):
    kind: Literal["discrete"]
    num: Coefficients
    den: Coefficients


class NoFeedbackConfig(_Model):
    """Open loop: the feedforward alone drives the plant."""

    kind: Literal["none"]


Plant = Annotated[MassPlant | TransferFunctionPlant | DiscretePlant, Field(discriminator="kind")]
Feedback = Annotated[
    TransferFunctionFeedback | DiscreteFeedback | NoFeedbackConfig, Field(discriminator="kind")
]


# ---------------------------------------------------------------- feedforward
def _one_message(message: str):
    """Collapse a union's per-member errors into one readable message."""

    def validate(value, handler):
        try:
            return handler(value)
        except ValidationError:
            raise ValueError(message) from None

    return WrapValidator(validate)


BasisName = Literal["position", "velocity", "acceleration", "jerk", "snap"]
BasisEntry = Annotated[
    BasisName | Coefficients,
    _one_message(f"must be one of {', '.join(DERIVATIVE_ORDERS)} or a list of q^-1 coefficients"),
]
Shaper = Annotated[
    Literal["plant_numerator"] | Coefficients,
    _one_message("must be 'plant_numerator' or a list of q^-1 coefficients"),
]


class Feedforward(_Model):
    """``C_r = B`` (shaper) and ``C_ff = Psi^T theta`` (Definition 2)."""

    basis: list[BasisEntry] = Field(min_length=1, description="basis functions psi_i (eq. 6)")
    shaper: Shaper = Field(PLANT_NUMERATOR, description="input shaper C_r (eq. 39)")
    theta_init: list[Annotated[float, Field(allow_inf_nan=False)]] = Field(
        description="initial parameter, one value per basis function"
    )


# ---------------------------------------------------------------- reference
class Limits(_Model):
    velocity: PositiveFloat = Field(description="[m/s]")
    acceleration: PositiveFloat = Field(description="[m/s^2]")
    jerk: PositiveFloat = Field(description="[m/s^3]")
    snap: PositiveFloat = Field(description="[m/s^4]")


class MoveConfig(_Model):
    """One task's move; missing fields take the reference's values."""

    distance: Annotated[float, Field(allow_inf_nan=False)]
    limits: Limits | None = None
    dwell: Annotated[float, Field(ge=0, allow_inf_nan=False)] | None = None


class PointToPoint(_Model):
    """A sequence of fourth-order point-to-point moves, one per task."""

    kind: Literal["point_to_point"]
    distance: Annotated[float, Field(allow_inf_nan=False)] = Field(description="[m]")
    limits: Limits
    dwell: Annotated[float, Field(ge=0, allow_inf_nan=False)] = Field(
        description="settling time after each move [s]"
    )
    alternate: bool = Field(True, description="reverse every other move (back and forth)")
    start: Annotated[float, Field(allow_inf_nan=False)] = 0.0
    moves: list[MoveConfig] | None = Field(
        None, description="per-task moves, repeated cyclically over the tasks"
    )


Reference = Annotated[PointToPoint, Field(discriminator="kind")]


# ---------------------------------------------------------------- noise and estimator
class Noise(_Model):
    variance: Annotated[float, Field(ge=0, allow_inf_nan=False)] = Field(
        description="sigma_v^2 of white Gaussian noise on y [m^2]"
    )


class EstimatorConfig(_Model):
    """``mode``: none, batch (Procedure 1) or online (Procedure 2)."""

    mode: Literal["none", "batch", "online"]
    method: Literal["ls"] = "ls"
    forgetting: Annotated[float, Field(gt=0, le=1)] = Field(1.0, description="online: lambda")
    initial_covariance: PositiveFloat = Field(1e3, description="online: P0 = p0 I")
    initial_window: Annotated[int, Field(ge=0)] = Field(
        0, description="online: samples for P(t0) = (Phi^T Phi)^-1; 0 uses p0"
    )
    covariance_limit: PositiveFloat | None = Field(
        None, description="online: bound on trace(P) (default trace(P0) when lambda < 1)"
    )


class Config(_Model):
    """A complete ffopt experiment."""

    name: Annotated[str, Field(min_length=1, pattern=r"^[A-Za-z0-9_.\-]+$")]
    seed: Annotated[int, Field(ge=0)]
    sample_time: PositiveFloat = Field(description="Ts [s]")
    tasks: Annotated[int, Field(ge=1)]
    plant: Plant
    feedback: Feedback
    feedforward: Feedforward
    reference: Reference
    noise: Noise
    estimator: EstimatorConfig


# ---------------------------------------------------------------- YAML with line numbers
class _Loader(yaml.SafeLoader):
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


def parse_yaml(text: str) -> Any:
    return yaml.load(text, Loader=_Loader)


def _line_map(text: str) -> dict[tuple, int]:
    """Map each dotted path of the document to its 1-based line."""
    lines: dict[tuple, int] = {}

    def walk(node, path):
        lines.setdefault(path, node.start_mark.line + 1)
        if isinstance(node, yaml.MappingNode):
            for key, value in node.value:
                lines[(*path, key.value)] = key.start_mark.line + 1
                walk(value, (*path, key.value))
        elif isinstance(node, yaml.SequenceNode):
            for i, item in enumerate(node.value):
                walk(item, (*path, i))

    root = yaml.compose(text, Loader=_Loader)
    if root is not None:
        walk(root, ())
    return lines


def _data_path(data: Any, loc: tuple) -> tuple:
    """Turn a pydantic error location into a path in the data.

    A discriminated union puts the tag (the ``kind`` value) into the location right after the
    union's own key; it is dropped here.
    """
    path: list = []
    cur = data
    for item in loc:
        if isinstance(cur, dict) and isinstance(cur.get("kind"), str) and item == cur["kind"]:
            cur = dict(cur, kind=None)  # the tag, once
            continue
        if isinstance(cur, dict):
            path.append(item)
            cur = cur.get(item)
        elif isinstance(cur, list) and isinstance(item, int) and 0 <= item < len(cur):
            path.append(item)
            cur = cur[item]
        elif cur is None and not path:
            path.append(item)
    return tuple(path)


def _dotted(path: tuple) -> str:
    return ".".join(str(p) for p in path) if path else "(top level)"


def apply_overrides(data: Any, overrides: list[str]) -> tuple[dict, set[tuple]]:
    """Apply ``dotted.key=value`` overrides (value parsed as YAML); returns the paths set."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise InputError("the config must be a mapping of keys to values")
    touched: set[tuple] = set()
    for item in overrides:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise InputError(f"--set {item}: expected dotted.key=value")
        parts = key.strip().split(".")
        try:
            value = parse_yaml(raw)
        except yaml.YAMLError as exc:
            raise InputError(f"--set {key}: value is not valid YAML ({exc})") from None
        cur: Any = data
        path: list = []
        for part in parts[:-1]:
            index: Any = int(part) if isinstance(cur, list) and part.isdigit() else part
            path.append(index)
            if isinstance(cur, dict):
                cur = cur.setdefault(index, {})
            elif isinstance(cur, list) and isinstance(index, int) and index < len(cur):
                cur = cur[index]
            else:
                raise InputError(f"--set {key}: {_dotted(tuple(path))} is not a mapping")
            if cur is None:
                raise InputError(f"--set {key}: {_dotted(tuple(path))} is empty")
        last: Any = parts[-1]
        if isinstance(cur, list) and last.isdigit() and int(last) < len(cur):
            cur[int(last)] = value
            last = int(last)
        elif isinstance(cur, dict):
            cur[last] = value
        else:
            raise InputError(f"--set {key}: {_dotted(tuple(path))} is not a mapping")
        touched.add((*path, last))
    return data, touched


def _semantic_problems(cfg: Config) -> list[tuple[tuple, str]]:
    """Checks across fields that pydantic's per-field validation cannot express."""
    problems = []
    ff = cfg.feedforward
    if len(ff.theta_init) != len(ff.basis):
        problems.append(
            (
                ("feedforward", "theta_init"),
                f"has {len(ff.theta_init)} values but feedforward.basis has {len(ff.basis)} "
                "functions",
            )
        )
    for which in ("plant", "feedback"):
        model = getattr(cfg, which)
        if not hasattr(model, "num"):
            continue
        num, den = model.num, model.den
        if not any(den):
            problems.append(((which, "den"), "must have a non-zero coefficient"))
        elif model.kind == "discrete":
            if den[0] == 0.0:
                problems.append(((which, "den"), "den[0] must be non-zero (causal system)"))
            if which == "plant" and num[0] != 0.0:
                problems.append(
                    ((which, "num"), "the discrete plant must be strictly proper: num[0] must be 0")
                )
        elif len(_trim(num)) > len(_trim(den)):
            problems.append(((which, "num"), "improper: degree of num exceeds degree of den"))
    return problems


def _trim(c: list[float]) -> list[float]:
    """Drop leading zeros (descending powers of s)."""
    i = 0
    while i < len(c) - 1 and c[i] == 0.0:
        i += 1
    return c[i:]


def load_config(path: str | Path, overrides: list[str] | None = None) -> Config:
    """Read, override and validate a config file; all problems in one :class:`InputError`."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise InputError(f"{path}: file not found") from None
    except (IsADirectoryError, PermissionError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read ({exc.__class__.__name__})") from None
    return config_from_text(text, str(path), overrides or [])


def config_from_text(text: str, source: str, overrides: list[str] | None = None) -> Config:
    """Validate YAML ``text`` (``source`` names it in messages)."""
    try:
        data = parse_yaml(text)
        lines = _line_map(text)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark else 0
        raise InputError(f"{source}:{line}: (yaml): {exc.problem or exc}") from None
    except yaml.YAMLError as exc:
        raise InputError(f"{source}: (yaml): {exc}") from None
    data, touched = apply_overrides(data, overrides or [])

    def where(path: tuple, message: str) -> str:
        set_here = any(t[: len(path)] == path for t in touched) if path else False
        if set_here or any(path[:n] in touched for n in range(1, len(path) + 1)):
            return f"--set {_dotted(path)}: {message}"
        for n in range(len(path), -1, -1):
            if path[:n] in lines:
                return f"{source}:{lines[path[:n]]}: {_dotted(path)}: {message}"
        return f"{source}: {_dotted(path)}: {message}"

    try:
        cfg = Config.model_validate(data)
    except ValidationError as exc:
        messages = []
        for err in exc.errors():
            p = _data_path(data, tuple(err["loc"]))
            messages.append(where(p, err["msg"].removeprefix("Value error, ")))
        raise InputError(messages[0], lines=messages) from None
    problems = _semantic_problems(cfg)
    if problems:
        messages = [where(p, m) for p, m in problems]
        raise InputError(messages[0], lines=messages)
    return cfg


def dump_config(cfg: Config) -> str:
    """The resolved config as YAML: loading it back reproduces the same run."""
    return yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False)


def parse_resolved(text: str) -> dict:
    """A resolved config stored in a result file, as plain data (no validation)."""
    return parse_yaml(text)


def format_yaml(data: dict) -> str:
    return yaml.safe_dump(data, sort_keys=False)


def json_schema() -> dict:
    return Config.model_json_schema()


# ---------------------------------------------------------------- to the core
def _system(model):
    if isinstance(model, MassPlant):
        return RigidBodyMass(model.mass)
    if isinstance(model, TransferFunctionPlant | TransferFunctionFeedback):
        return ContinuousTransferFunction(tuple(model.num), tuple(model.den), model.discretization)
    if isinstance(model, DiscretePlant | DiscreteFeedback):
        return DiscreteTransferFunction(tuple(model.num), tuple(model.den))
    if isinstance(model, NoFeedbackConfig):
        return NoFeedback()
    raise TypeError(model)  # pragma: no cover - exhaustive over the unions


def _limits(model: Limits) -> CoreLimits:
    return CoreLimits(model.velocity, model.acceleration, model.jerk, model.snap)


def _reference(cfg: Config) -> PointToPointSequence:
    ref = cfg.reference
    if ref.moves:
        moves = tuple(
            CoreMove(
                m.distance,
                _limits(m.limits or ref.limits),
                ref.dwell if m.dwell is None else m.dwell,
            )
            for m in ref.moves
        )
    else:
        moves = (CoreMove(ref.distance, _limits(ref.limits), ref.dwell),)
    return PointToPointSequence(moves, cfg.tasks, ref.alternate, ref.start)


def _estimator(cfg: EstimatorConfig):
    if cfg.mode == "none":
        return NoEstimator()
    if cfg.mode == "batch":
        return BatchLeastSquares()
    return RecursiveLeastSquares(
        forgetting=cfg.forgetting,
        initial_covariance=cfg.initial_covariance,
        initial_window=cfg.initial_window,
        covariance_limit=cfg.covariance_limit,
    )


def _basis(entry, index: int):
    if isinstance(entry, str):
        return DifferenceBasis(entry, DERIVATIVE_ORDERS[entry])
    return PolynomialBasis(f"psi{index + 1}", tuple(entry))


def build_experiment(cfg: Config) -> Experiment:
    """The core experiment described by a validated config."""
    ff = cfg.feedforward
    return Experiment(
        name=cfg.name,
        seed=cfg.seed,
        sample_time=cfg.sample_time,
        plant=_system(cfg.plant),
        feedback=_system(cfg.feedback),
        basis=tuple(_basis(b, i) for i, b in enumerate(ff.basis)),
        shaper=ff.shaper if isinstance(ff.shaper, str) else tuple(ff.shaper),
        theta_init=tuple(ff.theta_init),
        reference=_reference(cfg),
        noise_variance=cfg.noise.variance,
        estimator=_estimator(cfg.estimator),
    )
