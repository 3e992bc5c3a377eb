"""Two frames (+ dt, + optional body rates and velocity) -> one ``FlowSample``; and the
per-stream state.

``flow_sample`` is the pure function: every bad input raises ``ValueError``. ``FlowEstimator``
wraps it for a stream of frames and turns the recoverable problems of a live stream into samples
with ``valid=False`` and a ``reason`` (see its docstring for which are which).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ofpilot.flow import _kernels
from ofpilot.flow.attitude import mean_body_rates
from ofpilot.flow.config import FlowConfig
from ofpilot.flow.derotation import camera_rates_rad_s
from ofpilot.flow.dis import create_dis, dis_flow
from ofpilot.flow.foe import focus_of_expansion_from_flow_px, window_split_for
from ofpilot.flow.hs import solve
from ofpilot.flow.validation import check_field, check_gray
from ofpilot.flow.windows import window_statistics
from ofpilot.messages import (
    Attitude,
    BodyRates,
    BodyVelocity,
    CameraIntrinsics,
    FlowSample,
    WindowFigures,
)


def _rates_finite(body_rates: BodyRates) -> bool:
    return all(
        math.isfinite(x)
        for x in (
            body_rates.roll_rate_rad_s,
            body_rates.pitch_rate_rad_s,
            body_rates.yaw_rate_rad_s,
        )
    )


def invalid_sample(
    *, t_prev_s: float, t_curr_s: float, reason: str, method: str, derotated: bool = False
) -> FlowSample:
    """A sample that carries only a reason: every figure 0, ``valid=False``."""
    return FlowSample(
        t_prev_s=t_prev_s,
        t_curr_s=t_curr_s,
        figures=WindowFigures.zero(),
        valid=False,
        reason=reason,
        derotated=derotated,
        method=method,
    )


def _compute(
    p: np.ndarray,
    c: np.ndarray,
    *,
    t_prev_s: float,
    t_curr_s: float,
    config: FlowConfig,
    intrinsics: CameraIntrinsics,
    body_rates: BodyRates | None,
    initial: tuple[np.ndarray, np.ndarray] | None,
    mount_pitch_rad: float,
    body_velocity: BodyVelocity | None = None,
    dis: Any = None,
) -> tuple[FlowSample, np.ndarray, np.ndarray]:
    """The flow step on validated float32 frames."""
    if config.method == "dis":
        u, v = dis_flow(p, c, initial=initial, dis=dis)
        ix, iy, _ = _kernels._gradients(p, c)
    else:
        if initial is None:
            u0 = np.zeros(p.shape, np.float32)
            v0 = np.zeros(p.shape, np.float32)
        else:
            u0, v0 = initial
        u, v, ix, iy = solve(
            p,
            c,
            alpha=config.alpha,
            iterations=config.iterations,
            u0=u0,
            v0=v0,
            levels=config.pyramid_levels,
            second_order_data_term=config.second_order_data_term,
        )
    derotate = config.derotate and body_rates is not None
    omega = (
        camera_rates_rad_s(body_rates, mount_pitch_rad=mount_pitch_rad)
        if derotate and body_rates is not None
        else None
    )
    flow_foe = (
        focus_of_expansion_from_flow_px(
            u,
            v,
            ix,
            iy,
            dt_s=t_curr_s - t_prev_s,
            intrinsics=intrinsics,
            omega_cam_rad_s=omega,
            texture_threshold=config.texture_threshold,
        )
        if config.foe_split and config.foe_source == "flow"
        else None
    )
    split, foe = window_split_for(
        body_velocity,
        config=config,
        intrinsics=intrinsics,
        mount_pitch_rad=mount_pitch_rad,
        flow_foe_px=flow_foe,
    )
    figures = window_statistics(
        u,
        v,
        ix,
        iy,
        dt_s=t_curr_s - t_prev_s,
        config=config,
        intrinsics=intrinsics,
        omega_cam_rad_s=omega,
        split=split,
    )
    sample = FlowSample(
        t_prev_s=t_prev_s,
        t_curr_s=t_curr_s,
        figures=figures,
        valid=True,
        reason=None,
        derotated=derotate,
        method=config.method,
        foe_x_px=foe[0] if foe is not None else math.nan,
        foe_y_px=foe[1] if foe is not None else math.nan,
        foe_sideslip_rad=(
            math.atan((foe[0] - intrinsics.cx_px) / intrinsics.fx_px)
            if foe is not None and flow_foe is not None
            else math.nan
        ),
    )
    return sample, u, v


def flow_sample(
    prev: np.ndarray,
    curr: np.ndarray,
    *,
    t_prev_s: float,
    t_curr_s: float,
    config: FlowConfig,
    intrinsics: CameraIntrinsics,
    body_rates: BodyRates | None = None,
    initial: tuple[np.ndarray, np.ndarray] | None = None,
    mount_pitch_rad: float = 0.0,
    body_velocity: BodyVelocity | None = None,
) -> tuple[FlowSample, np.ndarray, np.ndarray]:
    """The whole flow step for one frame pair.

    Parameters
    ----------
    prev, curr : ndarray, shape (H, W), uint8 (or float, finite)
        Prepared frames (``prepare_frame``) taken at ``t_prev_s`` and ``t_curr_s``.
    t_prev_s, t_curr_s : float
        Sample times, seconds on the caller's clock; ``t_curr_s > t_prev_s``.
    config : FlowConfig
        Method, HS parameters, pyramid levels, windows, thresholds, derotation switch.
    intrinsics : CameraIntrinsics
        At the frames' size (H, W).
    body_rates : BodyRates, optional
        FRD body rates over the frame interval, rad/s; used only when ``config.derotate``.
        ``sample.derotated`` says whether the rotational flow was removed.
    initial : (ndarray, ndarray), optional
        Warm start (u0, v0) in px/frame, each (H, W).
    mount_pitch_rad : float
        Camera mount pitch about body y, rad, positive nose-up (``camera.mount_pitch_deg``).
    body_velocity : BodyVelocity, optional
        FRD body velocity at the frame pair, m/s; used only when ``config.foe_split``: the
        windows split at (and the EOF r vectors start from) the focus of expansion it predicts
        (``ofpilot.flow.foe``). ``sample.foe_x_px``/``foe_y_px`` say where (NaN: the centre,
        also when it is None or too slow along the optical axis).

    Returns
    -------
    sample : FlowSample
        ``compute_time_s`` is 0.0 (the core reads no clock; the caller fills it in).
    u, v : ndarray, shape (H, W), float32
        The flow field, px/frame, before derotation.

    Raises
    ------
    ValueError
        Bad frames (shape, channels, NaN/inf, empty), intrinsics of another size, non-finite
        times or ``t_curr_s <= t_prev_s``, non-finite body rates, velocity or mount pitch, a
        bad warm start.
    """
    p = check_gray("prev", prev)
    c = check_gray("curr", curr)
    if p.shape != c.shape:
        raise ValueError(f"prev and curr shapes differ: {p.shape} vs {c.shape}")
    h, w = p.shape
    if (intrinsics.width_px, intrinsics.height_px) != (w, h):
        raise ValueError(
            f"intrinsics are for {intrinsics.width_px}x{intrinsics.height_px}, frames are {w}x{h}"
        )
    if not (math.isfinite(t_prev_s) and math.isfinite(t_curr_s)):
        raise ValueError(f"sample times must be finite, got {t_prev_s!r}, {t_curr_s!r}")
    if t_curr_s <= t_prev_s:
        raise ValueError(f"dt must be > 0: t_curr_s {t_curr_s!r} <= t_prev_s {t_prev_s!r}")
    if body_rates is not None and not _rates_finite(body_rates):
        raise ValueError(f"body_rates must be finite, got {body_rates!r}")
    if body_velocity is not None and not body_velocity.is_finite():
        raise ValueError(f"body_velocity must be finite, got {body_velocity!r}")
    if not math.isfinite(mount_pitch_rad):
        raise ValueError(f"mount_pitch_rad must be finite, got {mount_pitch_rad!r}")
    init = None
    if initial is not None:
        if not isinstance(initial, tuple) or len(initial) != 2:
            raise ValueError("initial must be a (u0, v0) tuple of arrays")
        init = (
            check_field("initial u0", initial[0], p.shape),
            check_field("initial v0", initial[1], p.shape),
        )
    return _compute(
        p,
        c,
        t_prev_s=float(t_prev_s),
        t_curr_s=float(t_curr_s),
        config=config,
        intrinsics=intrinsics,
        body_rates=body_rates,
        initial=init,
        mount_pitch_rad=float(mount_pitch_rad),
        body_velocity=body_velocity,
    )


class FlowEstimator:
    """The flow step for a stream of prepared frames: keeps the previous frame and the last
    field (the warm start when ``config.warm_start``). Deterministic: the same frames, times and
    rates give identical samples.

    ``intrinsics`` are at capture size; they are scaled to each prepared frame's size.

    ``update`` raises ``ValueError`` only for caller bugs: a frame that is not a 2-D numeric
    array of at least 3x3 pixels. Problems of a live stream give a sample with ``valid=False``
    and a ``reason``:

    - frame with NaN/inf, or non-finite ``t_s``: the frame is dropped, the state is kept (the
      next good frame pairs with the last good one);
    - frame shape changed, or ``t_s`` not after the previous frame's: the estimator restarts
      from this frame (no warm start);
    - non-finite body rates while ``config.derotate``: the flow is computed and the state
      advances, but the sample is not derotated and is marked invalid;
    - non-finite velocity while ``config.foe_split``: the same, the sample is marked invalid
      (the balance and EOF halves cannot be placed);
    - a pair that turned more than ``config.max_pair_rotation_rad`` between its frames (the
      derotation rates x dt; ``config.derotate`` on): the flow is computed and the state
      advances, but the sample is marked invalid;
    - with ``attitude`` given (the attitude at each frame's exposure), the derotation rate of a
      pair is the rotation between the two frames' attitudes over their dt
      (``ofpilot.flow.attitude.mean_body_rates``), not one rate sample; a non-finite attitude
      on either frame of the pair while ``config.derotate`` marks the sample invalid.
    """

    def __init__(
        self, config: FlowConfig, intrinsics: CameraIntrinsics, *, mount_pitch_rad: float = 0.0
    ) -> None:
        if not math.isfinite(mount_pitch_rad):
            raise ValueError(f"mount_pitch_rad must be finite, got {mount_pitch_rad!r}")
        self._config = config
        self._intrinsics = intrinsics
        self._mount_pitch_rad = float(mount_pitch_rad)
        self._scaled: dict[tuple[int, int], CameraIntrinsics] = {}
        self._dis: Any = create_dis() if config.method == "dis" else None
        self._prev: np.ndarray | None = None
        self._t_prev_s = 0.0
        self._field: tuple[np.ndarray, np.ndarray] | None = None
        self._attitude_prev: Attitude | None = None

    @property
    def last_field(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(u, v) of the last computed pair, px/frame, or None."""
        return self._field

    def reset(self) -> None:
        """Forget the previous frame and the warm start."""
        self._prev = None
        self._field = None
        self._attitude_prev = None

    def _intrinsics_for(self, w: int, h: int) -> CameraIntrinsics:
        k = self._scaled.get((w, h))
        if k is None:
            k = self._intrinsics.scaled(w, h)
            self._scaled[(w, h)] = k
        return k

    def _restart(self, frame: np.ndarray, t_s: float, attitude: Attitude | None) -> None:
        self._prev = frame
        self._t_prev_s = t_s
        self._field = None
        self._attitude_prev = attitude

    def update(
        self,
        prepared: np.ndarray,
        *,
        t_s: float,
        body_rates: BodyRates | None = None,
        body_velocity: BodyVelocity | None = None,
        attitude: Attitude | None = None,
    ) -> FlowSample | None:
        """Feed the next prepared frame taken at ``t_s`` (s), with the FRD body rates (rad/s)
        and body velocity (m/s) measured at it, and optionally the attitude at its exposure
        (then the pair's derotation uses the rotation between the two frames' attitudes); the
        sample of the pair it closes, or None for the very first frame."""
        if not isinstance(prepared, np.ndarray) or prepared.ndim != 2:
            shape = getattr(prepared, "shape", None)
            raise ValueError(f"prepared must be a 2-D grayscale array, got shape {shape}")
        method = self._config.method
        t_prev = self._t_prev_s if self._prev is not None else t_s
        if not math.isfinite(t_s):
            return invalid_sample(
                t_prev_s=t_prev, t_curr_s=t_s, reason="t_s not finite", method=method
            )
        try:
            frame = check_gray("prepared", prepared).copy()
        except ValueError as e:
            if "NaN" not in str(e):
                raise
            return invalid_sample(
                t_prev_s=t_prev, t_curr_s=t_s, reason="frame contains NaN/inf", method=method
            )
        if self._prev is None:
            self._restart(frame, t_s, attitude)
            return None
        if frame.shape != self._prev.shape:
            old = self._prev.shape
            self._restart(frame, t_s, attitude)
            return invalid_sample(
                t_prev_s=t_prev,
                t_curr_s=t_s,
                reason=f"frame shape changed from {old[1]}x{old[0]} to "
                f"{frame.shape[1]}x{frame.shape[0]}",
                method=method,
            )
        if t_s <= self._t_prev_s:
            self._restart(frame, t_s, attitude)
            return invalid_sample(
                t_prev_s=t_prev, t_curr_s=t_s, reason="non-positive dt", method=method
            )
        attitude_prev, self._attitude_prev = self._attitude_prev, attitude
        if attitude is not None:
            # The rotation between the two exposures, not a rate sample near one of them.
            if attitude.is_finite() and attitude_prev is not None and attitude_prev.is_finite():
                body_rates = mean_body_rates(attitude_prev, attitude, float(t_s) - self._t_prev_s)
            else:
                body_rates = BodyRates(math.nan, math.nan, math.nan)
        bad_rates = body_rates is not None and not _rates_finite(body_rates)
        limit = self._config.max_pair_rotation_rad
        turned = (
            math.hypot(
                body_rates.roll_rate_rad_s, body_rates.pitch_rate_rad_s, body_rates.yaw_rate_rad_s
            )
            * (float(t_s) - self._t_prev_s)
            if body_rates is not None and not bad_rates
            else 0.0
        )
        bad_velocity = body_velocity is not None and not body_velocity.is_finite()
        h, w = frame.shape
        sample, u, v = _compute(
            self._prev,
            frame,
            t_prev_s=self._t_prev_s,
            t_curr_s=float(t_s),
            config=self._config,
            intrinsics=self._intrinsics_for(w, h),
            body_rates=None if bad_rates else body_rates,
            initial=self._field if self._config.warm_start else None,
            mount_pitch_rad=self._mount_pitch_rad,
            body_velocity=None if bad_velocity else body_velocity,
            dis=self._dis,
        )
        self._prev = frame
        self._t_prev_s = float(t_s)
        self._field = (u, v)
        if bad_rates and self._config.derotate:
            return invalid_sample(
                t_prev_s=sample.t_prev_s,
                t_curr_s=sample.t_curr_s,
                reason=(
                    "attitude unknown at a frame of the pair: cannot derotate"
                    if attitude is not None
                    else "body rates not finite: cannot derotate"
                ),
                method=method,
            )
        if limit > 0.0 and turned > limit and self._config.derotate:
            return invalid_sample(
                t_prev_s=sample.t_prev_s,
                t_curr_s=sample.t_curr_s,
                reason=f"turned {turned:.3f} rad between the frames, over "
                f"flow.max_pair_rotation_rad {limit:g}",
                method=method,
                derotated=sample.derotated,
            )
        if bad_velocity and self._config.foe_split:
            return invalid_sample(
                t_prev_s=sample.t_prev_s,
                t_curr_s=sample.t_curr_s,
                reason="velocity not finite: cannot split at the focus of expansion",
                method=method,
                derotated=sample.derotated,
            )
        return sample
