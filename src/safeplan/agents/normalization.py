"""Running observation normalisation for S learners at once (``ddpg.normalize_obs``).

Each learner row keeps the mean and variance of every observation feature over all
the observations its actor has driven on, merged batch by batch exactly (Chan, Golub
and LeVeque 1979), and its networks take ``(obs - mean) / sqrt(var + VAR_FLOOR)``,
clipped to +-CLIP. The replay buffer keeps raw observations, so a sampled batch is
read with the statistics of the moment, as the acting actor reads it.
"""

from __future__ import annotations

import numpy as np
import torch

CLIP = 10.0  # as SB3's VecNormalize: one outlier cannot saturate the first layer
# the env's observation is already in units of order one: a feature that never varied
# in training (an empty neighbour slot) is amplified at most 100x when it does, not 1e4x
VAR_FLOOR = 1e-4
STATE_KEYS = ("mean", "var", "count")


class RunningNormalizer:
    """Per-row running mean and variance of ``dim`` features; ``rows`` learners."""

    def __init__(self, rows: int, dim: int):
        self.mean = np.zeros((rows, dim))
        self.var = np.ones((rows, dim))  # with count 0 the input passes unchanged
        self.count = np.zeros(rows)

    def update(self, obs: np.ndarray, mask: np.ndarray) -> None:
        """Merge the observations ``obs`` (rows, N, dim) where ``mask`` (rows, N) holds."""
        weight = mask.astype(np.float64)[..., None]
        n = weight.sum(axis=1)  # (rows, 1)
        seen = n[:, 0] > 0
        if not seen.any():
            return
        safe_n = np.maximum(n, 1.0)
        batch_mean = (obs * weight).sum(axis=1) / safe_n
        batch_var = (((obs - batch_mean[:, None]) ** 2) * weight).sum(axis=1) / safe_n
        count = self.count[:, None]
        total = count + n
        delta = batch_mean - self.mean
        safe_total = np.maximum(total, 1.0)
        mean = self.mean + delta * n / safe_total
        var = (self.var * count + batch_var * n + delta**2 * count * n / safe_total) / safe_total
        self.mean[seen], self.var[seen] = mean[seen], var[seen]
        self.count[seen] = total[seen, 0]

    def apply(self, obs: np.ndarray) -> np.ndarray:
        """(rows, N, dim) observations as the networks take them (float32)."""
        scaled = (obs - self.mean[:, None]) / np.sqrt(self.var[:, None] + VAR_FLOOR)
        return np.clip(scaled, -CLIP, CLIP).astype(np.float32)

    def take(self, rows: list[int] | np.ndarray) -> RunningNormalizer:
        """The given rows alone (copies)."""
        out = RunningNormalizer(len(rows), self.mean.shape[1])
        out.copy_rows(np.arange(len(rows)), self, np.asarray(rows))
        return out

    def copy_rows(self, dst: np.ndarray, source: RunningNormalizer, src: np.ndarray) -> None:
        """Rows ``dst`` of this one become rows ``src`` of ``source``."""
        self.mean[dst], self.var[dst], self.count[dst] = (
            source.mean[src],
            source.var[src],
            source.count[src],
        )

    def state_dict(self) -> dict[str, torch.Tensor]:
        """Tensors only, for checkpoints."""
        return {key: torch.from_numpy(getattr(self, key).copy()) for key in STATE_KEYS}

    def load_state_dict(self, state: dict) -> None:
        """Load a ``state_dict`` of the same shape; anything else raises ValueError
        naming the part."""
        for key in STATE_KEYS:
            value = state.get(key) if isinstance(state, dict) else None
            if not isinstance(value, torch.Tensor):
                raise ValueError(f"observation statistics lack {key!r}")
            array = value.detach().cpu().numpy().astype(np.float64)
            if array.shape != getattr(self, key).shape:
                raise ValueError(
                    f"observation statistics {key!r} have shape {array.shape}, "
                    f"need {getattr(self, key).shape}"
                )
            if not np.isfinite(array).all() or (key != "mean" and (array < 0).any()):
                raise ValueError(f"observation statistics {key!r} hold invalid values")
            setattr(self, key, array)
