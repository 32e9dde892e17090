"""A trajectory's side of a match: :class:`QueryFingerprint`, the hashes of its frames.

Every frame is hashed at window (1, 0, 0); up to :data:`PROBE_FRAMES` informative frames,
evenly spread, at every search window, from which the window is chosen; every frame at the
chosen window on demand. Its noise scale (:attr:`QueryFingerprint.noise_bits`) is how many
bits a half-pixel shift flips. :meth:`QueryFingerprint.mirrored` gives the fingerprint of the
frames flipped left-right.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .fingerprint import (
    DEFAULT_NOISE_BITS,
    MIN_NOISE_BITS,
    REGIONS,
    blurred_stacks,
    hash_stacks,
    query_windows,
)

PROBE_FRAMES = 24  # frames of a trajectory hashed at every window to choose one


@dataclass(frozen=True)
class QueryFingerprint:
    """A trajectory's frame hashes: every frame at window (1, 0, 0) (``base``, (regions, N));
    up to PROBE_FRAMES informative frames, evenly spread, at every search window
    (``probe_hashes``, (windows, regions, P)) to choose the window; every frame at the chosen
    window on demand (:meth:`hashes_at`, cached). The crop of a corpus is one per video, so a
    probe of the frames finds it; hashing every frame at every window cost ~85 % of a match."""

    base: np.ndarray
    informative: np.ndarray  # (N,) bool
    timestamps_s: np.ndarray  # (N,)
    windows: tuple[tuple[float, float, float], ...]
    probe: np.ndarray  # (P,) frame indices
    probe_hashes: np.ndarray
    noise_bits: float  # distance of window (1, 0, 0) to its half-pixel shifts: the noise scale
    is_mirrored: bool = False  # hashes of the frames flipped left-right
    _blurred: list = field(default_factory=list, repr=False, compare=False)
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def of(
        cls,
        frames: Sequence[np.ndarray] | np.ndarray,
        timestamps_s: np.ndarray,
        windows: Sequence[tuple[float, float, float]] | None = None,
    ) -> QueryFingerprint:
        if windows is None:
            windows = query_windows(frames[0].shape[:2] if len(frames) else None)
        blurred, informative = blurred_stacks(frames, REGIONS)
        return cls._of_stacks(blurred, informative, timestamps_s, tuple(windows), False)

    @classmethod
    def _of_stacks(cls, blurred, informative, timestamps_s, windows, mirrored):
        base = hash_stacks(blurred, informative, windows[:1], REGIONS)[0]
        rows = np.flatnonzero(informative)
        if len(rows) > PROBE_FRAMES:
            rows = rows[np.round(np.linspace(0, len(rows) - 1, PROBE_FRAMES)).astype(int)]
        probe_stacks = [np.ascontiguousarray(stack[:, :, rows]) for stack in blurred]
        probe_hashes = hash_stacks(probe_stacks, np.ones(len(rows), bool), windows, REGIONS)
        times = np.asarray(timestamps_s, np.float64)
        noise = _noise_bits(probe_hashes, windows)
        return cls(base, informative, times, windows, rows, probe_hashes, noise, mirrored, blurred)

    def mirrored(self) -> QueryFingerprint:
        """The fingerprint of the same frames flipped left-right (the low-pass is symmetric,
        so the blurred stacks are flipped, not recomputed)."""
        flipped = [np.ascontiguousarray(stack[:, ::-1, :]) for stack in self._blurred]
        return QueryFingerprint._of_stacks(
            flipped, self.informative, self.timestamps_s, self.windows, not self.is_mirrored
        )

    def hashes_at(self, window: int) -> np.ndarray:
        """(regions, N) hashes of every frame at one of the windows."""
        if window == 0:
            return self.base
        if window not in self._cache:
            self._cache[window] = hash_stacks(
                self._blurred, self.informative, self.windows[window : window + 1], REGIONS
            )[0]
        return self._cache[window]

    def __len__(self) -> int:
        return self.base.shape[-1]


def _noise_bits(hashes: np.ndarray, windows: Sequence[tuple[float, float, float]]) -> float:
    """How many bits a half-pixel shift of the frames flips (mean over the probe frames,
    regions and the shifted windows at scale 1): the trajectory's own hash noise, which grows
    as its resolution falls (about 2 bits at 128 px, 4 at 64 px)."""
    shifted = [i for i, (k, dx, dy) in enumerate(windows) if k == 1.0 and (dx, dy) != (0, 0)]
    if not shifted or hashes.shape[-1] == 0:
        return DEFAULT_NOISE_BITS
    flips = [np.bitwise_count(hashes[0] ^ hashes[i]).mean() for i in shifted]
    return max(MIN_NOISE_BITS, float(np.mean(flips)))
