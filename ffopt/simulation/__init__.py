"""The closed loop of Figs. 1-2: preparation, the compiled per-sample kernel, results."""

from ffopt.simulation.experiment import Experiment, PreparedLoop, prepare
from ffopt.simulation.noise import noise_signal
from ffopt.simulation.results import RunResult, TaskSummary
from ffopt.simulation.run import simulate

__all__ = [
    "Experiment",
    "PreparedLoop",
    "RunResult",
    "TaskSummary",
    "noise_signal",
    "prepare",
    "simulate",
]
