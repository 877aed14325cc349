"""Per-episode plants built ahead: the next episode of each of N wings, started and with its step matrix.

With per-episode plants (drawn wings, drawn speeds, an air-data error) a reset needs that
episode's own zero-order hold; built for the few wings that reset at one step it costs
milliseconds of fixed overhead. The next episode's random numbers are already drawn (a
wing's block of :data:`~flutter_env.plant.starts.EPISODE_CHUNK` starts), so its start and matrix
are a function of them: :meth:`Prefetch.fill` builds them for many wings in one batched call,
:meth:`Prefetch.take` hands them over at a reset. An entry is valid for one episode number only
(the wing's episode count when it was built, so reseeding must :meth:`Prefetch.clear` it);
nothing here draws random numbers, so the streams are those of the single environment.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from flutter_env.arrays import FloatArray
from flutter_env.plant.batch import object_array, transposed
from flutter_env.plant.kernel import Kernel
from flutter_env.plant.starts import EpisodeStarts, episode_starts, observed_speeds
from flutter_env.plant.step import columns_into, columns_of

__all__ = ["Prefetch"]


class Prefetch:
    """The next episodes of N wings built ahead (see the module docstring)."""

    def __init__(self, kernel: Kernel, N: int) -> None:
        self.kernel = kernel
        self.N = N
        self.episode = np.full(N, -1, dtype=np.int64)  # the episode number each entry is for
        self.taken = N  # entries handed over since the last fill (all stale at first)
        self.fields: dict[str, np.ndarray] = {}  # the starts' entries built ahead, each (N, ...)
        self._absent: dict[str, None] = dict.fromkeys(EpisodeStarts.__dataclass_fields__)  # (the others: None)
        self.T: FloatArray | None = None  # (k_used, n_own, N) each entry's step matrix (its own rows), transposed
        self.Cx: FloatArray | None = None  # (N, p, 8), only if the sensor matrix varies (Kernel.cx_varies)

    def clear(self, idx: NDArray[np.intp] | slice = slice(None)) -> None:
        """Forget the entries ``idx`` (all by default): their generators were reseeded."""
        self.episode[idx] = -1
        self.taken = self.N

    def ready(self, idx: NDArray[np.intp], episodes: NDArray[np.int64]) -> NDArray[np.bool_]:
        return self.episode[idx] == episodes

    def fill(
        self, idx: NDArray[np.intp], episodes: NDArray[np.int64], U: FloatArray, Zn: FloatArray, keys: np.ndarray
    ) -> None:
        """Build the starts of episodes ``episodes`` of wings ``idx`` from their rows of random numbers."""
        kernel = self.kernel
        cfg, L = kernel.cfg, kernel.layout
        starts = episode_starts(cfg, U, Zn, keys)
        params = starts.params if starts.params is not None else [cfg.params] * len(idx)
        m = kernel.step_matrices(starts.u, list(params), observed_speeds(starts.u, starts.bias), starts.param_table)
        if self.T is None:
            self.T = np.empty((L.k_used, L.n_own, self.N))
        columns_into(self.T, idx, transposed(m.F[:, : L.n_own], L.k_used))
        if kernel.cx_varies:
            if self.Cx is None:
                self.Cx = np.empty((self.N, *m.blocks.Cx.shape[1:]))
            self.Cx[idx] = m.blocks.Cx
        for name, value in vars(starts).items():
            if value is None or name == "param_table":  # (what the matrices were built from)
                continue
            value = object_array(list(value)) if name == "params" else np.asarray(value)
            store = self.fields.get(name)
            if store is None:
                store = self.fields[name] = np.empty((self.N, *value.shape[1:]), dtype=value.dtype)
                self._absent.pop(name)
            store[idx] = value
        self.episode[idx] = episodes
        self.taken = 0

    def take(self, idx: NDArray[np.intp]) -> tuple[EpisodeStarts, tuple[FloatArray, FloatArray | None]]:
        """The prefetched starts of wings ``idx`` (all ready) and their step matrices' rows and sensor matrices
        (``None`` when the sensor matrix is every wing's); the matrices' own rows (k_used, n_own, len(idx))."""
        assert self.T is not None
        starts = EpisodeStarts(**self._absent, **{name: store[idx] for name, store in self.fields.items()})
        self.episode[idx] = -1
        self.taken += len(idx)
        return starts, (columns_of(self.T, idx), self.Cx[idx] if self.Cx is not None else None)
