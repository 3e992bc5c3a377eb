"""Input checks at the public boundary of the flow core: a ValueError naming what is wrong."""

from __future__ import annotations

import math

import numpy as np


def check_gray(name: str, img: object) -> np.ndarray:
    """A finite, non-empty 2-D numeric image, returned as a C-contiguous float32 array."""
    if not isinstance(img, np.ndarray):
        raise ValueError(f"{name} must be a numpy array, got {type(img).__name__}")
    if img.ndim != 2:
        shape = "x".join(str(s) for s in img.shape)
        raise ValueError(
            f"{name} must be a 2-D grayscale image (H, W), got shape {shape}"
            + (" (3 channels: convert with prepare_frame)" if img.ndim == 3 else "")
        )
    if img.size == 0:
        raise ValueError(f"{name} is empty (shape {img.shape})")
    if min(img.shape) < 3:
        raise ValueError(f"{name} must be at least 3x3 pixels, got {img.shape[1]}x{img.shape[0]}")
    if not (np.issubdtype(img.dtype, np.integer) or np.issubdtype(img.dtype, np.floating)):
        raise ValueError(f"{name} must be an integer or float image, got dtype {img.dtype}")
    out = np.ascontiguousarray(img, dtype=np.float32)
    if np.issubdtype(img.dtype, np.floating) and not np.isfinite(out).all():
        raise ValueError(f"{name} contains NaN or inf")
    return out


def check_field(name: str, f: object, shape: tuple[int, ...]) -> np.ndarray:
    """A finite float field of the given shape, as C-contiguous float32."""
    if not isinstance(f, np.ndarray):
        raise ValueError(f"{name} must be a numpy array, got {type(f).__name__}")
    if f.shape != shape:
        raise ValueError(f"{name} has shape {f.shape}, expected {shape} (the frames' shape)")
    out = np.ascontiguousarray(f, dtype=np.float32)
    if not np.isfinite(out).all():
        raise ValueError(f"{name} contains NaN or inf")
    return out


def check_alpha_iterations(alpha: float, iterations: int) -> None:
    if isinstance(alpha, bool) or not isinstance(alpha, (int, float)) or not math.isfinite(alpha):
        raise ValueError(f"alpha must be a finite number, got {alpha!r}")
    if alpha <= 0:
        raise ValueError(f"alpha must be > 0 (intensity units), got {alpha!r}")
    if isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer)):
        raise ValueError(f"iterations must be an integer, got {iterations!r}")
    if iterations <= 0:
        raise ValueError(f"iterations must be > 0, got {iterations!r}")


def check_hs_inputs(
    prev: object,
    curr: object,
    *,
    alpha: float,
    iterations: int,
    initial: tuple[np.ndarray, np.ndarray] | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Validate the arguments of ``horn_schunck``; return float32 prev, curr, u0, v0."""
    check_alpha_iterations(alpha, iterations)
    p = check_gray("prev", prev)
    c = check_gray("curr", curr)
    if p.shape != c.shape:
        raise ValueError(f"prev and curr shapes differ: {p.shape} vs {c.shape}")
    if initial is None:
        z = np.zeros(p.shape, np.float32)
        return p, c, z, z.copy()
    if not isinstance(initial, tuple) or len(initial) != 2:
        raise ValueError("initial must be a (u0, v0) tuple of arrays")
    u0 = check_field("initial u0", initial[0], p.shape)
    v0 = check_field("initial v0", initial[1], p.shape)
    return p, c, u0, v0
