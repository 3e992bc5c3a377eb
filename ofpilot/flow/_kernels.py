"""Numba kernels of the Horn-Schunck solver (the hot path, docs/design.md §7); no validation.

Layout and arithmetic
---------------------
Images are float32, C-contiguous, shape (H, W). The flow fields live in *padded* arrays of shape
(H, W + 2) whose first and last column repeat their neighbours (replicate border = the
zero-normal-derivative boundary condition of HS); rows outside the image are clamped.

Per pixel the data term is folded into three float32 coefficients (``_coefficients``)::

    s = 1 / sqrt(alpha^2 + Ix^2 + Iy^2),   a = Ix s,   b = Iy s,   c = It s

so that eqs 9-10 become, with ū, v̄ the classic HS average (1/6 edge, 1/12 corner neighbours)::

    t = a ū + b v̄ + c,   u' = ū - a t,   v' = v̄ - b t

which is algebraically eqs 9-10 (Ix (Ix ū + Iy v̄ + It) / (alpha^2 + Ix^2 + Iy^2) = a t) and reads
3 coefficient arrays instead of 4 (28 bytes and 26 flops per pixel per iteration).

Temporal blocking
-----------------
A Jacobi iteration of row i needs rows i-1, i, i+1 of the previous iterate, so ``block``
iterations can run as a wavefront down the image: at step r, iterate k (1..block) updates row
r - k + 1, reading iterate k-1 from a ring of three rows. Only the input and the output of a sweep
touch full-size arrays; the intermediate iterates live in a few rows that stay in cache. Every
pixel sees exactly the same operations in the same order whatever the block depth, so the result
is bit-identical to ``block=1`` (the plain single-sweep kernel).

Single sweeps
-------------
With ``block=1`` the interior rows are iterated by ``_flat_sweep``: one loop over the padded rows
seen as a single long row (neighbours at ±1 and ±(W + 2)), so the loop set-up, the vectoriser's
overlap checks and the remainder are paid once per sweep instead of once per row (about 45 ns a
row, a third of a 160x120 row). Same arithmetic, same order: bit-identical to the wavefront.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# fastmath stays off: results must match the reference to < 1e-4 px and replay bit for bit.


@njit(cache=True, fastmath=False)
def _gradients(
    prev: np.ndarray, curr: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """Ix, Iy: fourth-order central differences (1/12)[1, -8, 0, 8, -1] of the mean frame
    (replicate border); It = curr - prev. float32 (H, W) each."""
    h, w = prev.shape
    m = np.empty((h, w), np.float32)
    ix = np.empty((h, w), np.float32)
    iy = np.empty((h, w), np.float32)
    it = np.empty((h, w), np.float32)
    half = np.float32(0.5)
    k1 = np.float32(8.0 / 12.0)
    k2 = np.float32(1.0 / 12.0)
    for i in range(h):
        for j in range(w):
            m[i, j] = half * (prev[i, j] + curr[i, j])
            it[i, j] = curr[i, j] - prev[i, j]
    for i in range(h):
        im1 = max(i - 1, 0)
        im2 = max(i - 2, 0)
        ip1 = min(i + 1, h - 1)
        ip2 = min(i + 2, h - 1)
        for j in range(w):
            jm1 = max(j - 1, 0)
            jm2 = max(j - 2, 0)
            jp1 = min(j + 1, w - 1)
            jp2 = min(j + 2, w - 1)
            ix[i, j] = k1 * (m[i, jp1] - m[i, jm1]) - k2 * (m[i, jp2] - m[i, jm2])
            iy[i, j] = k1 * (m[ip1, j] - m[im1, j]) - k2 * (m[ip2, j] - m[im2, j])
    return ix, iy, it


@njit(cache=True, fastmath=False, inline="always")
def _second_order_px(
    it: np.ndarray,
    du: np.ndarray,
    dv: np.ndarray,
    im: int,
    i: int,
    ip: int,
    jm: int,
    j: int,
    jp: int,
) -> float:  # pragma: no cover - compiled
    """``_second_order_it`` of one pixel, its neighbours' rows and columns given (clamped)."""
    e = np.float32(1.0 / 6.0)
    d = np.float32(1.0 / 12.0)
    two = np.float32(2.0)
    quarter = np.float32(0.25)
    ub = e * ((du[im, j] + du[ip, j]) + (du[i, jm] + du[i, jp])) + d * (
        (du[im, jm] + du[im, jp]) + (du[ip, jm] + du[ip, jp])
    )
    vb = e * ((dv[im, j] + dv[ip, j]) + (dv[i, jm] + dv[i, jp])) + d * (
        (dv[im, jm] + dv[im, jp]) + (dv[ip, jm] + dv[ip, jp])
    )
    c = it[i, j]
    txx = (it[i, jp] + it[i, jm]) - two * c
    tyy = (it[ip, j] + it[im, j]) - two * c
    txy = quarter * ((it[ip, jp] - it[ip, jm]) - (it[im, jp] - it[im, jm]))
    return c + d * (ub * ub * txx + two * ub * vb * txy + vb * vb * tyy)


@njit(cache=True, fastmath=False)
def _second_order_it(
    it: np.ndarray, du: np.ndarray, dv: np.ndarray
) -> np.ndarray:  # pragma: no cover - compiled
    """It + (r·∇)² It / 12, float32 (H, W): the temporal derivative corrected to second order
    in the displacement r = (ū, v̄), the classic HS average of (du, dv) (``hs`` module
    docstring). (r·∇)² It = ū² Itxx + 2 ū v̄ Itxy + v̄² Ityy with 3-point second differences,
    replicate border; float32 in that order. The interior columns run without index clamps
    (so the loop vectorises: 4x faster), the two border columns apart."""
    h, w = it.shape
    out = np.empty((h, w), np.float32)
    for i in range(h):
        im = max(i - 1, 0)
        ip = min(i + 1, h - 1)
        for j in range(1, w - 1):
            out[i, j] = _second_order_px(it, du, dv, im, i, ip, j - 1, j, j + 1)
        for j in (0, w - 1):
            out[i, j] = _second_order_px(it, du, dv, im, i, ip, max(j - 1, 0), j, min(j + 1, w - 1))
    return out


# error_model="numpy": no zero-division test per pixel (alpha^2 > 0 so there is none to catch),
# which lets the loop vectorise: 0.14 -> 0.03 ms at 320x240, the same bits.
@njit(cache=True, fastmath=False, error_model="numpy")
def _coefficients(
    ix: np.ndarray, iy: np.ndarray, it: np.ndarray, alpha2: float
) -> np.ndarray:  # pragma: no cover - compiled
    """The folded data-term coefficients, (3, H, W) float32: a, b, c (module docstring)."""
    h, w = ix.shape
    coef = np.empty((3, h, w), np.float32)
    al2 = np.float32(alpha2)
    one = np.float32(1.0)
    for i in range(h):
        for j in range(w):
            gx = ix[i, j]
            gy = iy[i, j]
            s = one / np.sqrt(al2 + gx * gx + gy * gy)
            coef[0, i, j] = gx * s
            coef[1, i, j] = gy * s
            coef[2, i, j] = it[i, j] * s
    return coef


@njit(cache=True, fastmath=False, error_model="numpy")
def _coefficients_warped(
    ix: np.ndarray,
    iy: np.ndarray,
    it: np.ndarray,
    u0: np.ndarray,
    v0: np.ndarray,
    inside: np.ndarray,
    alpha2: float,
) -> np.ndarray:  # pragma: no cover - compiled
    """``_coefficients`` of the data term linearised about (u0, v0), It_lin = It - Ix u0 - Iy v0
    (float32, in that order), with all three zero where the warped sample left the image (no
    data there: smoothness alone fills it in). One pass instead of four NumPy ones."""
    h, w = ix.shape
    coef = np.empty((3, h, w), np.float32)
    al2 = np.float32(alpha2)
    one = np.float32(1.0)
    zero = np.float32(0.0)
    for i in range(h):
        for j in range(w):
            gx = ix[i, j]
            gy = iy[i, j]
            gt = it[i, j] - gx * u0[i, j] - gy * v0[i, j]
            s = one / np.sqrt(al2 + gx * gx + gy * gy)
            keep = inside[i, j]
            coef[0, i, j] = gx * s if keep else zero
            coef[1, i, j] = gy * s if keep else zero
            coef[2, i, j] = gt * s if keep else zero
    return coef


@njit(cache=True, fastmath=False)
def _row_update(
    store: np.ndarray,
    coef: np.ndarray,
    i: int,
    r_up: int,
    r_mid: int,
    r_dn: int,
    r_out: int,
) -> None:  # pragma: no cover - compiled
    """One HS iteration (eqs 9-10) of image row ``i``: reads padded rows r_up, r_mid, r_dn of
    ``store`` (component 0 = u, 1 = v) and writes padded row r_out.

    All rows live in the one array ``store`` so that LLVM's vectoriser needs only a couple of
    runtime overlap checks (separate row views defeat it: 3x slower).
    """
    w = coef.shape[2]
    e = np.float32(1.0 / 6.0)
    d = np.float32(1.0 / 12.0)
    for j in range(w):
        # image column j is padded column j + 1; neighbours j and j + 2
        ub = e * (
            (store[0, r_up, j + 1] + store[0, r_dn, j + 1])
            + (store[0, r_mid, j] + store[0, r_mid, j + 2])
        ) + d * (
            (store[0, r_up, j] + store[0, r_up, j + 2])
            + (store[0, r_dn, j] + store[0, r_dn, j + 2])
        )
        vb = e * (
            (store[1, r_up, j + 1] + store[1, r_dn, j + 1])
            + (store[1, r_mid, j] + store[1, r_mid, j + 2])
        ) + d * (
            (store[1, r_up, j] + store[1, r_up, j + 2])
            + (store[1, r_dn, j] + store[1, r_dn, j + 2])
        )
        t = coef[0, i, j] * ub + coef[1, i, j] * vb + coef[2, i, j]
        store[0, r_out, j + 1] = ub - coef[0, i, j] * t
        store[1, r_out, j + 1] = vb - coef[1, i, j] * t
    for q in range(2):
        store[q, r_out, 0] = store[q, r_out, 1]
        store[q, r_out, w + 1] = store[q, r_out, w]


@njit(cache=True, fastmath=False)
def _sweep(
    store: np.ndarray, coef: np.ndarray, src: int, dst: int, ring: int, block: int
) -> None:  # pragma: no cover - compiled
    """``block`` Jacobi iterations from the field at rows src.. into rows dst.. of ``store``,
    in wavefront order; intermediate iterates use the 3-row rings starting at row ``ring``."""
    h = coef.shape[1]
    for r in range(h + block - 1):
        for k in range(1, block + 1):
            i = r - k + 1
            if i < 0 or i >= h:
                continue
            im = max(i - 1, 0)
            ip = min(i + 1, h - 1)
            if k == 1:
                r_up, r_mid, r_dn = src + im, src + i, src + ip
            else:
                base = ring + 3 * (k - 2)
                r_up, r_mid, r_dn = base + im % 3, base + i % 3, base + ip % 3
            r_out = dst + i if k == block else ring + 3 * (k - 1) + i % 3
            _row_update(store, coef, i, r_up, r_mid, r_dn, r_out)


@njit(cache=True, fastmath=False)
def _flat_sweep(
    us: np.ndarray,
    vs: np.ndarray,
    ud: np.ndarray,
    vd: np.ndarray,
    ca: np.ndarray,
    cb: np.ndarray,
    cc: np.ndarray,
    h: int,
    w: int,
) -> None:  # pragma: no cover - compiled
    """One Jacobi iteration of the interior rows 1..h-2 as a single loop over the padded rows.

    ``us, vs`` (source) and ``ud, vd`` (destination) are the fields flattened over padded rows
    of W + 2, ``ca, cb, cc`` the coefficients flattened the same way (zeros in the border
    columns). Treating the interior as one long row (neighbours at offsets ±1 and ±(W + 2))
    removes the per-row loop set-up. Index ``q`` is the upper-left neighbour, so every offset
    is non-negative (no wrap-around test per load). The border columns come out with junk and
    are then overwritten by the replicate border. Same operations in the same order as
    ``_row_update``, so the result is the same to the bit.
    """
    # offsets LLVM can see are >= 0: no wrap-around per load, so the loop vectorises
    s = max(w, 0) + 2
    s2 = 2 * s
    e = np.float32(1.0 / 6.0)
    d = np.float32(1.0 / 12.0)
    n = (h - 2) * s - 2
    for q in range(n):
        ub = e * ((us[q + 1] + us[q + s2 + 1]) + (us[q + s] + us[q + s + 2])) + d * (
            (us[q] + us[q + 2]) + (us[q + s2] + us[q + s2 + 2])
        )
        vb = e * ((vs[q + 1] + vs[q + s2 + 1]) + (vs[q + s] + vs[q + s + 2])) + d * (
            (vs[q] + vs[q + 2]) + (vs[q + s2] + vs[q + s2 + 2])
        )
        t = ca[q + s + 1] * ub + cb[q + s + 1] * vb + cc[q + s + 1]
        ud[q + s + 1] = ub - ca[q + s + 1] * t
        vd[q + s + 1] = vb - cb[q + s + 1] * t
    for i in range(1, h - 1):
        r = i * s
        ud[r] = ud[r + 1]
        ud[r + w + 1] = ud[r + w]
        vd[r] = vd[r + 1]
        vd[r + w + 1] = vd[r + w]


@njit(cache=True, fastmath=False)
def _iterate(
    coef: np.ndarray, u0: np.ndarray, v0: np.ndarray, iterations: int, block: int
) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """``iterations`` HS iterations from (u0, v0), ``block`` of them per sweep (``block=1``:
    whole-image single sweeps, ``_flat_sweep``; the result does not depend on ``block``).

    ``coef`` is (3, H, W): a, b, c of ``_coefficients``. Returns float32 (u, v), each (H, W).
    """
    h = coef.shape[1]
    w = coef.shape[2]
    depth = max(min(block, iterations), 1)
    # rows [0, h): field A; [h, 2h): field B; then (depth - 1) rings of 3 rows
    store = np.empty((2, 2 * h + 3 * max(depth - 1, 1), w + 2), np.float32)
    for i in range(h):
        for j in range(w):
            store[0, i, j + 1] = u0[i, j]
            store[1, i, j + 1] = v0[i, j]
        for q in range(2):
            store[q, i, 0] = store[q, i, 1]
            store[q, i, w + 1] = store[q, i, w]
    src = 0
    dst = h
    done = 0
    if depth == 1 and h >= 3:
        coefp = np.zeros((3, h * (w + 2)), np.float32)
        coefp.reshape(3, h, w + 2)[:, :, 1 : w + 1] = coef
        n = h * (w + 2)
        fa = (store[0, :h].reshape(n), store[1, :h].reshape(n))
        fb = (store[0, h : 2 * h].reshape(n), store[1, h : 2 * h].reshape(n))
        while done < iterations:
            if src == 0:
                _flat_sweep(fa[0], fa[1], fb[0], fb[1], coefp[0], coefp[1], coefp[2], h, w)
            else:
                _flat_sweep(fb[0], fb[1], fa[0], fa[1], coefp[0], coefp[1], coefp[2], h, w)
            _row_update(store, coef, 0, src, src, src + 1, dst)
            _row_update(store, coef, h - 1, src + h - 2, src + h - 1, src + h - 1, dst + h - 1)
            src, dst = dst, src
            done += 1
    while done < iterations:
        k = min(depth, iterations - done)
        _sweep(store, coef, src, dst, 2 * h, k)
        src, dst = dst, src
        done += k
    return store[0, src : src + h, 1 : w + 1].copy(), store[1, src : src + h, 1 : w + 1].copy()


@njit(cache=True, fastmath=False, inline="always")
def _cubic_weight(t: float) -> float:  # pragma: no cover - compiled
    """Keys cubic convolution kernel, a = -0.5 (Catmull-Rom)."""
    t = abs(t)
    if t < 1.0:
        return (1.5 * t - 2.5) * t * t + 1.0
    if t < 2.0:
        return ((-0.5 * t + 2.5) * t - 4.0) * t + 2.0
    return 0.0


@njit(cache=True, fastmath=False)
def _warp_cubic(
    img: np.ndarray, u: np.ndarray, v: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """img sampled at (x + u, y + v) by cubic convolution (replicated border), and a mask of the
    samples inside the image. Cubic, not bilinear: bilinear interpolation blurs the warped
    frame by an amount that depends on the sub-pixel phase, which biases the flow.

    Row by row in two passes: the sample positions and the 4 + 4 Keys weights of every pixel
    of the row (no loads from ``img``, so LLVM vectorises it), then the 4x4 taps. The sums run
    in the order of the plain per-pixel 4x4 loop: the same bits.
    """
    h, w = img.shape
    out = np.empty((h, w), np.float32)
    inside = np.empty((h, w), np.bool_)
    bx = np.empty(w, np.int64)
    by = np.empty(w, np.int64)
    wxs = np.empty((4, w), np.float64)
    wys = np.empty((4, w), np.float64)
    for i in range(h):
        for j in range(w):
            x = j + u[i, j]
            y = i + v[i, j]
            inside[i, j] = (x >= 0.0) & (x <= w - 1) & (y >= 0.0) & (y <= h - 1)
            x = min(max(x, 0.0), w - 1.0)
            y = min(max(y, 0.0), h - 1.0)
            x0 = int(np.floor(x))
            y0 = int(np.floor(y))
            fx = x - x0
            fy = y - y0
            bx[j] = x0
            by[j] = y0
            for m in range(4):
                wxs[m, j] = _cubic_weight(m - 1 - fx)
                wys[m, j] = _cubic_weight(m - 1 - fy)
        for j in range(w):
            x0 = bx[j]
            y0 = by[j]
            xa = min(max(x0 - 1, 0), w - 1)
            xb = min(max(x0, 0), w - 1)
            xc = min(max(x0 + 1, 0), w - 1)
            xd = min(max(x0 + 2, 0), w - 1)
            acc = 0.0
            for m in range(4):
                yy = min(max(y0 + m - 1, 0), h - 1)
                row = 0.0
                row += wxs[0, j] * img[yy, xa]
                row += wxs[1, j] * img[yy, xb]
                row += wxs[2, j] * img[yy, xc]
                row += wxs[3, j] * img[yy, xd]
                acc += wys[m, j] * row
            out[i, j] = acc
    return out, inside


@njit(cache=True, fastmath=False)
def _window_sums(
    u: np.ndarray,
    v: np.ndarray,
    ix: np.ndarray,
    iy: np.ndarray,
    inv_dt: float,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    omega: np.ndarray,
    h_rows: tuple[int, int],
    v_cols: tuple[int, int],
    exclusion_r2: float,
    texture_g2: float,
    split: np.ndarray,
) -> np.ndarray:  # pragma: no cover - compiled
    """Sums over the calculation windows, float64 (see ``windows.window_statistics``).

    ``omega`` (3,) is the camera angular rate (x right, y down, z forward) in rad/s whose
    rotational flow is subtracted (zeros: no derotation). ``split`` (6,) float64, px: the
    column and row the halves split at (a pixel exactly on it belongs to neither half), the
    point the EOF r vectors start from, and how far each half reaches from the split column
    and row (inf: to the image edge). Returns 24 float64: [0:4] Σ|F| over left, right,
    up, down (rad/s); [4:8] their pixel counts; [8:11] Ση over left, right, whole horizontal
    window (1/s); [11:14] their counts; [16:20] textured-pixel counts L, R, U, D; [20:22]
    Ση over the vertical window's upper and lower halves (1/s), [22:24] their counts.
    """
    h, w = u.shape
    out = np.zeros(24, np.float64)
    wx, wy, wz = omega[0], omega[1], omega[2]
    sx, sy, ex, ey, reach_x, reach_y = split[0], split[1], split[2], split[3], split[4], split[5]
    for i in range(h):
        in_h = h_rows[0] <= i < h_rows[1]
        yn = (i - cy) / fy
        vert = -1 if abs(i - sy) > reach_y else (0 if i < sy else (1 if i > sy else -1))
        for j in range(w):
            in_v = v_cols[0] <= j < v_cols[1]
            if not (in_h or in_v):
                continue
            xn = (j - cx) / fx
            # pixel flow in px/s minus the rotational field (Longuet-Higgins & Prazdny)
            fu = u[i, j] * inv_dt - fx * (xn * yn * wx - (1.0 + xn * xn) * wy + yn * wz)
            fv = v[i, j] * inv_dt - fy * ((1.0 + yn * yn) * wx - xn * yn * wy - xn * wz)
            mag = np.sqrt((fu / fx) ** 2 + (fv / fy) ** 2)  # rad/s
            textured = 1.0 if ix[i, j] * ix[i, j] + iy[i, j] * iy[i, j] > texture_g2 else 0.0
            rx = j - ex
            ry = i - ey
            r2 = rx * rx + ry * ry
            use_eta = r2 >= exclusion_r2 and r2 > 0.0
            eta = (fu * rx + fv * ry) / r2 if use_eta else 0.0  # eq 18, 1/s
            if in_h:
                side = -1 if abs(j - sx) > reach_x else (0 if j < sx else (1 if j > sx else -1))
                if side >= 0:
                    out[side] += mag
                    out[4 + side] += 1.0
                    out[16 + side] += textured
                    if use_eta:
                        out[8 + side] += eta
                        out[11 + side] += 1.0
                if use_eta:
                    out[10] += eta
                    out[13] += 1.0
            if in_v and vert >= 0:
                out[2 + vert] += mag
                out[6 + vert] += 1.0
                out[18 + vert] += textured
                if use_eta:
                    out[20 + vert] += eta
                    out[22 + vert] += 1.0
    return out


@njit(cache=True, fastmath=False)
def _foe_line_pixels(
    u: np.ndarray,
    v: np.ndarray,
    ix: np.ndarray,
    iy: np.ndarray,
    dt_s: float,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    omega: np.ndarray,
    derotate: bool,
    texture_g2: np.ndarray,
    min_flow2_px2_s2: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """The pixels ``foe.focus_of_expansion_from_flow_px`` fits its lines to, in one pass:
    (Fx, Fy) px/s of each textured pixel whose (derotated) flow is at least the minimum, and
    its column and row, each (n,) float64 in row-major order.

    The arithmetic is the NumPy version's, operation for operation (flow / dt, minus the
    rotational field of ``derotation.rotational_flow_px_s``; the texture test in the dtype of
    the gradients, against ``texture_g2`` (1,) in that dtype, as NumPy makes it), so the same
    pixels and figures come out, to the bit."""
    h, w = u.shape
    n_max = h * w
    fu_out = np.empty(n_max)
    fv_out = np.empty(n_max)
    xs = np.empty(n_max)
    ys = np.empty(n_max)
    g2_min = texture_g2[0]
    wx, wy, wz = omega[0], omega[1], omega[2]
    x_of = np.empty(w)
    for j in range(w):
        x_of[j] = (j - cx) / fx
    n = 0
    for i in range(h):
        y = (i - cy) / fy
        for j in range(w):
            g2 = ix[i, j] * ix[i, j] + iy[i, j] * iy[i, j]  # in the gradients' dtype
            fu = np.float64(u[i, j]) / dt_s
            fv = np.float64(v[i, j]) / dt_s
            if derotate:
                x = x_of[j]
                fu = fu - fx * (x * y * wx - (1.0 + x * x) * wy + y * wz)
                fv = fv - fy * ((1.0 + y * y) * wx - x * y * wy - x * wz)
            # Written whether or not the pixel qualifies, kept by advancing n only if it does:
            # no branch on the (noisy) texture test to mispredict.
            fu_out[n] = fu
            fv_out[n] = fv
            xs[n] = j
            ys[n] = i
            keep = (g2 >= g2_min) & (fu * fu + fv * fv >= min_flow2_px2_s2)
            n += 1 if keep else 0
    return fu_out[:n], fv_out[:n], xs[:n], ys[:n]
