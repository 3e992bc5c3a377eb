"""Synthetic frame pairs: a seeded texture warped by a known motion with ``cv2.remap``.

The pairs are rendered like a camera sees them: the texture and the warp at ``UP`` times the
resolution, then each frame area-averaged down (``cv2.INTER_AREA``) to the test size, so that
the interpolation of the warp does not blur one frame of the pair more than the other.

The ``exact_`` pairs have no interpolation at all: a periodic band-limited texture whose Fourier
series is evaluated at the moved sample points (for comparing flow schemes, where the error of
the warp would otherwise count against them).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ofpilot.messages import CameraIntrinsics

FPS_HZ = 8.0
UP = 4
DT_S = 1.0 / FPS_HZ


def texture(width_px: int, height_px: int, *, seed: int = 0, sigma_px: float = 2.0) -> np.ndarray:
    """Blurred seeded noise, contrast-stretched to about 128 ± 40, float32 (H, W)."""
    rng = np.random.default_rng(seed)
    n = rng.standard_normal((height_px, width_px)).astype(np.float32)
    n = cv2.GaussianBlur(n, (0, 0), sigma_px)
    n = (n - n.mean()) / n.std() * 40.0 + 128.0
    return np.clip(n, 0.0, 255.0).astype(np.float32)


def grid(width_px: int, height_px: int) -> tuple[np.ndarray, np.ndarray]:
    return np.meshgrid(
        np.arange(width_px, dtype=np.float32), np.arange(height_px, dtype=np.float32)
    )


def remap(img: np.ndarray, src_x: np.ndarray, src_y: np.ndarray) -> np.ndarray:
    """curr(x) = img(src(x)), bicubic, reflected borders."""
    return cv2.remap(
        img,
        src_x.astype(np.float32),
        src_y.astype(np.float32),
        cv2.INTER_CUBIC,
        borderMode=cv2.BORDER_REFLECT,
    )


def translate(img: np.ndarray, dx_px: float, dy_px: float) -> np.ndarray:
    """The next frame when the scene moves by (dx, dy) px: flow is (dx, dy) everywhere."""
    x, y = grid(img.shape[1], img.shape[0])
    return remap(img, x - dx_px, y - dy_px)


def zoom(
    img: np.ndarray, scale: float, *, cx_px: float, cy_px: float, mask: np.ndarray | None = None
) -> np.ndarray:
    """The next frame when the scene expands by ``scale`` about (cx, cy): flow (s - 1)(p - c).

    With ``mask`` (bool, H x W) only the masked pixels take the zoomed image.
    """
    x, y = grid(img.shape[1], img.shape[0])
    out = remap(img, cx_px + (x - cx_px) / scale, cy_px + (y - cy_px) / scale)
    if mask is not None:
        out = np.where(mask, out, img).astype(np.float32)
    return out


def k_matrix(k: CameraIntrinsics) -> np.ndarray:
    return np.array([[k.fx_px, 0.0, k.cx_px], [0.0, k.fy_px, k.cy_px], [0.0, 0.0, 1.0]])


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def body_to_camera(mount_pitch_rad: float) -> np.ndarray:
    """R_bc: camera axes (x right, y down, z forward) as columns in FRD body coordinates, for a
    forward camera pitched nose-up by ``mount_pitch_rad``: the body's FRD frame rotated about
    its y axis, then the axes renamed (x_cam = y_body, y_cam = z_body, z_cam = x_body)."""
    rename = np.array([[0.0, 0, 1], [1, 0, 0], [0, 1, 0]])  # columns: x_cam, y_cam, z_cam
    return rot_y(mount_pitch_rad) @ rename


def rotate_camera(
    img: np.ndarray,
    k: CameraIntrinsics,
    *,
    roll_rad: float = 0.0,
    pitch_rad: float = 0.0,
    yaw_rad: float = 0.0,
    mount_pitch_rad: float = 0.0,
) -> np.ndarray:
    """The next frame after the body (FRD, starting level) turns by the given Euler angles
    (yaw, then pitch, then roll, as NED attitude), scene at infinity: a pure rotation."""
    r_bc = body_to_camera(mount_pitch_rad)
    r_wb2 = rot_z(yaw_rad) @ rot_y(pitch_rad) @ rot_x(roll_rad)
    kk = k_matrix(k)
    # a pixel x2 of the new frame sees world direction R_wb2 R_bc K^-1 x2; the old frame (body
    # level, R_wb1 = I) saw that direction at K R_bc^T R_wb2 R_bc K^-1 x2
    h_21 = kk @ r_bc.T @ r_wb2 @ r_bc @ np.linalg.inv(kk)
    x, y = grid(img.shape[1], img.shape[0])
    pts = np.stack([x.ravel(), y.ravel(), np.ones(x.size, np.float32)]).astype(np.float64)
    src = h_21 @ pts
    sx = (src[0] / src[2]).reshape(x.shape)
    sy = (src[1] / src[2]).reshape(x.shape)
    return remap(img, sx, sy)


def intrinsics(width_px: int, height_px: int, hfov_deg: float = 60.0) -> CameraIntrinsics:
    return CameraIntrinsics.from_hfov(
        width_px=width_px, height_px=height_px, hfov_rad=math.radians(hfov_deg)
    )


def _down(img: np.ndarray, width_px: int, height_px: int) -> np.ndarray:
    return cv2.resize(img, (width_px, height_px), interpolation=cv2.INTER_AREA)


def _to_base(coord_px: float, up: int) -> float:
    """A pixel coordinate at test size -> the same point at base (``up`` x) resolution."""
    return (coord_px + 0.5) * up - 0.5


def pair_translate(
    width_px: int, height_px: int, dx_px: float, dy_px: float, *, seed: int = 0, up: int = UP
) -> tuple[np.ndarray, np.ndarray]:
    """(prev, curr) float32: the scene moves by (dx, dy) px at test size."""
    base = texture(width_px * up, height_px * up, seed=seed, sigma_px=2.0 * up)
    prev = translate(base, 0.0, 0.0)
    curr = translate(base, dx_px * up, dy_px * up)
    return _down(prev, width_px, height_px), _down(curr, width_px, height_px)


def pair_zoom(
    width_px: int,
    height_px: int,
    scale: float,
    *,
    cx_px: float,
    cy_px: float,
    right_half_only: bool = False,
    seed: int = 0,
    up: int = UP,
) -> tuple[np.ndarray, np.ndarray]:
    """(prev, curr) float32: the scene expands by ``scale`` about (cx, cy) (test-size px);
    with ``right_half_only`` only the right half of the image (x > cx) expands."""
    base = texture(width_px * up, height_px * up, seed=seed, sigma_px=2.0 * up)
    bx, by = _to_base(cx_px, up), _to_base(cy_px, up)
    mask = None
    if right_half_only:
        x, _ = grid(base.shape[1], base.shape[0])
        mask = x > bx
    prev = translate(base, 0.0, 0.0)
    curr = zoom(base, scale, cx_px=bx, cy_px=by, mask=mask)
    return _down(prev, width_px, height_px), _down(curr, width_px, height_px)


def pair_rotate(
    k: CameraIntrinsics,
    *,
    roll_rad: float = 0.0,
    pitch_rad: float = 0.0,
    yaw_rad: float = 0.0,
    mount_pitch_rad: float = 0.0,
    zoom_scale: float = 1.0,
    seed: int = 0,
    up: int = UP,
) -> tuple[np.ndarray, np.ndarray]:
    """(prev, curr) float32: the body turns by the given angles (``rotate_camera``); with
    ``zoom_scale`` != 1 the scene also expands about the principal point first (forward
    motion towards a frontal plane)."""
    w, h = k.width_px, k.height_px
    kb = k.scaled(w * up, h * up)
    base = texture(w * up, h * up, seed=seed, sigma_px=2.0 * up)
    prev = translate(base, 0.0, 0.0)
    moved = base
    if zoom_scale != 1.0:
        moved = zoom(base, zoom_scale, cx_px=kb.cx_px, cy_px=kb.cy_px)
    curr = rotate_camera(
        moved,
        kb,
        roll_rad=roll_rad,
        pitch_rad=pitch_rad,
        yaw_rad=yaw_rad,
        mount_pitch_rad=mount_pitch_rad,
    )
    return _down(prev, w, h), _down(curr, w, h)


def _exact_spectrum(width_px: int, height_px: int, seed: int, sigma_px: float) -> np.ndarray:
    """Fourier coefficients (H, W) of seeded white noise low-passed by a Gaussian of
    ``sigma_px``, scaled to unit variance; no Nyquist terms, so the series is real everywhere."""
    rng = np.random.default_rng(seed)
    ky = 2.0 * np.pi * np.fft.fftfreq(height_px)
    kx = 2.0 * np.pi * np.fft.fftfreq(width_px)
    f = np.fft.fft2(rng.standard_normal((height_px, width_px)))
    f *= np.exp(-0.5 * sigma_px**2 * (ky[:, None] ** 2 + kx[None, :] ** 2))
    f[height_px // 2, :] = 0.0
    f[:, width_px // 2] = 0.0
    return f / np.fft.ifft2(f).real.std()


def _exact_render(f: np.ndarray, xs_px: np.ndarray, ys_px: np.ndarray) -> np.ndarray:
    """128 + 40 t(y, x) at rows ``ys_px`` x columns ``xs_px``, float32: the series summed."""
    h, w = f.shape
    ky = 2.0 * np.pi * np.fft.fftfreq(h)
    kx = 2.0 * np.pi * np.fft.fftfreq(w)
    ey = np.exp(1j * np.outer(ys_px, ky)) / h
    ex = np.exp(1j * np.outer(kx, xs_px)) / w
    return (128.0 + 40.0 * (ey @ f @ ex).real).astype(np.float32)


def exact_pair_translate(
    width_px: int,
    height_px: int,
    dx_px: float,
    dy_px: float,
    *,
    seed: int = 0,
    sigma_px: float = 2.0,
) -> tuple[np.ndarray, np.ndarray]:
    """(prev, curr) float32 of the band-limited texture: curr(x) = prev(x - d), flow d."""
    f = _exact_spectrum(width_px, height_px, seed, sigma_px)
    x = np.arange(width_px, dtype=np.float64)
    y = np.arange(height_px, dtype=np.float64)
    return _exact_render(f, x, y), _exact_render(f, x - dx_px, y - dy_px)


def exact_pair_zoom(
    width_px: int,
    height_px: int,
    scale: float,
    *,
    cx_px: float,
    cy_px: float,
    seed: int = 0,
    sigma_px: float = 2.0,
) -> tuple[np.ndarray, np.ndarray]:
    """(prev, curr) float32 of the band-limited texture expanding by ``scale`` about (cx, cy):
    curr(x) = prev(c + (x - c) / scale), flow (scale - 1)(x - c)."""
    f = _exact_spectrum(width_px, height_px, seed, sigma_px)
    x = np.arange(width_px, dtype=np.float64)
    y = np.arange(height_px, dtype=np.float64)
    return _exact_render(f, x, y), _exact_render(
        f, cx_px + (x - cx_px) / scale, cy_px + (y - cy_px) / scale
    )
