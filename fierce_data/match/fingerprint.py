"""Frame fingerprints: DCT perceptual hashes of parent and trajectory frames.

**Fingerprint.** A frame gets two 64-bit DCT perceptual hashes (:func:`fingerprints`), one
of the whole (cropped) view and one of its central half (:data:`REGIONS`): the grey image is
low-passed and resampled with sub-pixel geometry to 32 x 32, its orthonormal 2-D DCT-II
(written with numpy) gives the 64 lowest-frequency AC coefficients in zig-zag order, and a
bit is set when its coefficient is above their median. The distance of two frames is the
mean Hamming distance of their two hashes (bits of 64). Re-encoding and resizing flip a bit
or two. Cropping shifts content and flips many: on the bundled 128 px sample a 2.5 % scale
mismatch costs about 4 bits and an integer-pixel crop that sits half a pixel off-centre 2 - 3
bits, as much as two rollouts of the same scene differ by. So parents are hashed at a grid
of centre crops (:data:`DEFAULT_CROPS`, 100 % to 70 % of each side in 2.5 % steps) and the
trajectory at a fine grid of windows (:func:`query_windows`: scales 100 % to 97.5 % in
0.25 % steps, each with centre shifts of about half a pixel), so that some (parent crop,
trajectory window) pair reproduces the corpus's crop within about 0.25 %. The central-half
hash is what tells apart sibling rollouts that share a scene (the whole-view hash alone left
the closest sibling of the sample within 1.5 bits of the true parent). Frames with almost
no contrast (blank views) have no hash.

**Noise scale.** How many bits a half-pixel shift flips in the trajectory's own frames
(:attr:`QueryFingerprint.noise_bits`) measures how noisy its hashes are: about 2 bits at
128 px, 4 at 64 px. Costs and confidences are in units of it, so one set of thresholds
serves both resolutions.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

HASH_BITS = 64
HASH_SIZE = 32  # the DCT is taken of a HASH_SIZE x HASH_SIZE grey image
DEFAULT_CROPS = tuple(round(1.0 - 0.025 * k, 4) for k in range(13))  # parent crops 1.0 ... 0.7
REGIONS = (1.0, 0.5)  # the whole (cropped) view and its central half, one hash each
QUERY_SCALES = tuple(round(1.0 - 0.0025 * k, 4) for k in range(11))  # 1.0 ... 0.975
DEFAULT_NOISE_BITS = 2.0  # a trajectory's hash noise when it cannot be measured
MIN_NOISE_BITS = 1.0
QUERY_SHIFT = 0.004  # of the width / height, at least half a pixel of the trajectory's frames
MIN_CONTRAST = 2.0  # grey-level standard deviation below which a frame has no hash
FINGERPRINT = "phash-dct32-zigzag64-median-regions1,0.5-v1"


_k = np.arange(HASH_SIZE)
_DCT = np.sqrt(2.0 / HASH_SIZE) * np.cos(
    np.pi * (2 * _k[None, :] + 1) * _k[:, None] / (2 * HASH_SIZE)
)
_DCT[0] /= np.sqrt(2.0)
_ZIGZAG = sorted(
    ((u, v) for u in range(HASH_SIZE) for v in range(HASH_SIZE)), key=lambda p: (p[0] + p[1], p[0])
)[1 : HASH_BITS + 1]
_ROWS = np.array([p[0] for p in _ZIGZAG])
_COLS = np.array([p[1] for p in _ZIGZAG])
# the zig-zag's 64 coefficients lie in the first 11 DCT rows and columns: only those are taken
_DCT_LOW = np.ascontiguousarray(_DCT[: max(_ROWS.max(), _COLS.max()) + 1])


def grey(frame: np.ndarray) -> np.ndarray:
    """A grey uint8 image of an RGB (H, W, 3) or grey (H, W) frame."""
    import cv2

    if frame.ndim == 2:
        return frame
    return cv2.cvtColor(np.ascontiguousarray(frame), cv2.COLOR_RGB2GRAY)


CHANNELS = 512  # OpenCV's most channels per image: frames are warped and blurred this many at once
BATCH_FRAMES = 8192  # resampled frames per DCT call (8 KB each in float64): about 64 MB


def _sample(stack: np.ndarray, keep: float, dx: float = 0.0, dy: float = 0.0) -> np.ndarray:
    """The centred window keeping ``keep`` of each side (its centre moved by dx, dy of the
    width / height) of every frame of a (H, W, T) stack, resampled to (T, HASH_SIZE,
    HASH_SIZE) with sub-pixel geometry: the stack was low-passed for the downscale
    (:func:`_blurred`), then is warped bilinearly (one OpenCV call per CHANNELS frames)."""
    import cv2

    h, w, count = stack.shape
    sx, sy = HASH_SIZE / (keep * w), HASH_SIZE / (keep * h)
    cx, cy = w / 2 + dx * w, h / 2 + dy * h
    matrix = np.array(
        [
            [sx, 0.0, 0.5 * sx - sx * cx + HASH_SIZE / 2 - 0.5],
            [0.0, sy, 0.5 * sy - sy * cy + HASH_SIZE / 2 - 0.5],
        ]
    )
    out = np.empty((count, HASH_SIZE, HASH_SIZE), np.float32)
    for start in range(0, count, CHANNELS):
        warped = cv2.warpAffine(
            np.ascontiguousarray(stack[:, :, start : start + CHANNELS]),
            matrix,
            (HASH_SIZE, HASH_SIZE),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REFLECT,
        )
        out[start : start + CHANNELS] = warped.reshape(HASH_SIZE, HASH_SIZE, -1).transpose(2, 0, 1)
    return out


def _blurred(stack: np.ndarray, region: float) -> np.ndarray:
    """A (H, W, T) float32 stack of grey frames low-passed for the downscale of a region."""
    import cv2

    h, w = stack.shape[:2]
    sigma_x, sigma_y = 0.5 * region * w / HASH_SIZE, 0.5 * region * h / HASH_SIZE
    if min(sigma_x, sigma_y) <= 0.3:
        return stack
    out = np.empty_like(stack)
    for start in range(0, stack.shape[2], CHANNELS):
        part = cv2.GaussianBlur(
            np.ascontiguousarray(stack[:, :, start : start + CHANNELS]),
            (0, 0),
            sigmaX=sigma_x,
            sigmaY=sigma_y,
        )
        out[:, :, start : start + CHANNELS] = part.reshape(h, w, -1)
    return out


def dct_hashes(small: np.ndarray) -> np.ndarray:
    """(T, HASH_SIZE, HASH_SIZE) images -> (T,) uint64 hashes: bit b set when zig-zag
    coefficient b is above the 64 coefficients' median."""
    coefficients = (_DCT_LOW @ small.astype(np.float64) @ _DCT_LOW.T)[:, _ROWS, _COLS]
    middle = np.sort(coefficients, axis=1)  # faster than partition for 64 values
    median = (middle[:, HASH_BITS // 2 - 1] + middle[:, HASH_BITS // 2]) / 2
    bits = coefficients > median[:, None]
    packed = np.packbits(bits, axis=1, bitorder="little")  # bit b of byte b // 8
    return np.ascontiguousarray(packed).view("<u8")[:, 0].astype(np.uint64)


def fingerprints(
    frames: Sequence[np.ndarray] | np.ndarray,
    windows: Sequence[tuple[float, float, float]] = ((1.0, 0.0, 0.0),),
    regions: Sequence[float] = REGIONS,
) -> tuple[np.ndarray, np.ndarray]:
    """Perceptual hashes of frames (RGB or grey) for every window (keep, dx, dy) and region.

    Returns ``(hashes, informative)``: uint64 ``(len(windows), len(regions), T)`` and bool
    ``(T,)``, False for a frame with (almost) no contrast, whose hashes are 0."""
    blurred, informative = blurred_stacks(frames, regions)
    return hash_stacks(blurred, informative, windows, regions), informative


def blurred_stacks(
    frames: Sequence[np.ndarray] | np.ndarray, regions: Sequence[float]
) -> tuple[list[np.ndarray], np.ndarray]:
    """Per region, the grey frames as one (H, W, T) float32 stack low-passed for its
    downscale; and which frames have contrast. The frames must share one size."""
    images = [grey(f) for f in frames]
    informative = np.array([float(i.std()) >= MIN_CONTRAST for i in images], bool)
    if not images:
        return [np.zeros((1, 1, 0), np.float32) for _ in regions], informative
    if len({i.shape for i in images}) > 1:
        raise ValueError(f"frames of one video differ in size: {sorted({i.shape for i in images})}")
    stack = np.stack(images, axis=-1).astype(np.float32)
    return [_blurred(stack, region) for region in regions], informative


def hash_stacks(
    stacks: list[np.ndarray],
    informative: np.ndarray,
    windows: Sequence[tuple[float, float, float]],
    regions: Sequence[float],
) -> np.ndarray:
    count = len(informative)
    out = np.zeros((len(windows), len(regions), count), np.uint64)
    if count == 0:
        return out
    group = max(1, BATCH_FRAMES // count)  # windows hashed by one DCT call
    for r, region in enumerate(regions):
        for start in range(0, len(windows), group):
            part = windows[start : start + group]
            samples = [_sample(stacks[r], keep * region, dx, dy) for keep, dx, dy in part]
            out[start : start + len(part), r] = dct_hashes(np.concatenate(samples)).reshape(
                len(part), count
            )
    out[:, :, ~informative] = 0
    return out


def phash(frame: np.ndarray, keep: float = 1.0) -> int:
    """The 64-bit perceptual hash of one frame's whole view (``keep``: centre crop)."""
    hashes, _ = fingerprints([frame], [(keep, 0.0, 0.0)], (1.0,))
    return int(hashes[0, 0, 0])


def hamming(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise Hamming distances (uint8) of two uint64 hash arrays: (..., len(a), len(b))."""
    return np.bitwise_count(a[..., :, None] ^ b[..., None, :])


def frame_distances(query: np.ndarray, parent: np.ndarray) -> np.ndarray:
    """(N, M) distances of N query frames to M parent steps, each (regions, T) uint64: the
    mean over regions of the Hamming distance, in bits of 64."""
    return summed_bits(query[:, :, None], parent[:, None, :]).astype(np.float32) / query.shape[0]


def summed_bits(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The Hamming distances of hashes ``a`` and ``b`` (broadcast, regions first) summed over
    the regions: small integers, exact in any dtype (uint16)."""
    total = np.bitwise_count(a[0] ^ b[0]).astype(np.uint16)
    for r in range(1, a.shape[0]):
        total += np.bitwise_count(a[r] ^ b[r])
    return total


def query_windows(
    frame_size: tuple[int, int] | None = None, scales: Sequence[float] = QUERY_SCALES
) -> list[tuple[float, float, float]]:
    """The windows (keep, dx, dy) a trajectory is hashed at: (1, 0, 0) first, then every
    scale with centre shifts of 0 and +-max(QUERY_SHIFT, half a pixel of ``frame_size``
    (h, w)) in x and y: an integer-pixel crop of the corpus is off-centre by up to half a
    pixel, which costs 2 - 3 bits of 64 unless searched for."""
    shift = QUERY_SHIFT
    if frame_size is not None:
        shift = max(shift, 0.5 / max(1, min(frame_size)))
    shifts = (-shift, 0.0, shift)
    windows = [(1.0, 0.0, 0.0)]
    for keep in scales:
        for dx in shifts:
            for dy in shifts:
                if (keep, dx, dy) != (1.0, 0.0, 0.0):
                    windows.append((keep, dx * keep, dy * keep))
    return windows
