"""A sequence of fourth-order point-to-point tasks: move, then dwell (settle), task after task."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ffopt.reference.base import ReferenceSignal
from ffopt.reference.profile import Limits, fourth_order_profile


@dataclass(frozen=True)
class Move:
    """One task: a move of ``distance`` [m] within ``limits``, then ``dwell`` [s] at rest."""

    distance: float
    limits: Limits
    dwell: float


@dataclass(frozen=True)
class PointToPointSequence:
    """``tasks`` moves taken cyclically from ``moves``; with ``alternate`` every other move is
    reversed so that the stage goes back and forth (the paper's Fig. 5)."""

    moves: tuple[Move, ...]
    tasks: int
    alternate: bool = True
    start: float = 0.0

    def describe(self) -> str:
        """One line for the report's inputs (stored with every result)."""

        def move_text(m: Move) -> str:
            lim = m.limits
            return (f"{m.distance} m, v {lim.velocity}, a {lim.acceleration}, j {lim.jerk}, "
                    f"s {lim.snap}, dwell {m.dwell} s")  # fmt: skip

        lead = "moves " if len(self.moves) > 1 else "moves of "
        return lead + "; ".join(move_text(m) for m in self.moves)

    def task_moves(self) -> list[tuple[float, Move]]:
        """(signed distance, move) of each task."""
        out = []
        for j in range(self.tasks):
            move = self.moves[j % len(self.moves)]
            sign = -1.0 if (self.alternate and j % 2 == 1) else 1.0
            out.append((sign * move.distance, move))
        return out

    def n_samples(self, sample_time: float) -> float:
        """How many samples :meth:`sample` would produce, computed without producing them (a
        float: it may be astronomically large for a careless config)."""
        per_move = []
        for move in self.moves:
            profile = fourth_order_profile(move.distance, move.limits, sample_time)
            n = (profile.duration + move.dwell) / sample_time
            per_move.append(max(n, 1.0) if n == n else float("inf"))
        full, rest = divmod(self.tasks, len(self.moves))
        return full * sum(per_move) + sum(per_move[:rest])

    @staticmethod
    def _task_length(profile, move: Move, sample_time: float) -> int:
        return max(round(profile.duration / sample_time) + round(move.dwell / sample_time), 1)

    def task_starts(self, sample_time: float) -> np.ndarray:
        """(tasks + 1,) the first sample of each task, then N: what :meth:`sample` gives as
        ``task_starts``, without sampling the signal."""
        lengths = {}  # per distinct (distance, move): tasks repeat a few moves
        for key in set(self.task_moves()):
            distance, move = key
            profile = fourth_order_profile(distance, move.limits, sample_time)
            lengths[key] = self._task_length(profile, move, sample_time)
        per_task = [lengths[key] for key in self.task_moves()]
        return np.concatenate([[0], np.cumsum(per_task)]).astype(np.int64)

    def sample(self, sample_time: float) -> ReferenceSignal:
        pieces = []
        starts = [0]
        position = 0.0  # relative to start (ReferenceSignal)
        shapes: dict[tuple[float, Move], np.ndarray] = {}  # each distinct move sampled once
        for distance, move in self.task_moves():
            shape = shapes.get((distance, move))
            if shape is None:
                profile = fourth_order_profile(distance, move.limits, sample_time)
                n = self._task_length(profile, move, sample_time)
                shape = shapes[distance, move] = profile.evaluate(np.arange(n) * sample_time)[0]
            pieces.append(position + shape)
            position += distance
            starts.append(starts[-1] + shape.size)
        return ReferenceSignal(np.concatenate(pieces), np.asarray(starts, dtype=np.int64),
                               float(self.start))  # fmt: skip
