"""Guidance configuration (docs/design.md §2): every gain, threshold, gate and limit of the law.

Units follow docs/design.md §2: balance magnitudes M in rad/s (angular flow rate, window means),
EOF η in 1/s (inverse time-to-contact, window means), heading in rad, heights in m, rates per
second.
Every field states its unit in its name or description.

Where the defaults come from
----------------------------
The defaults are tuned in the built-in simulator (``ofpilot sim table``; the runs and results
are recorded in ``docs/tuning.md``), starting from the scales a closed-loop prototype found
workable in these units: sigmoid slopes 20; frontal gain 1.5 (below ~1.2 the turn does not
saturate fast enough); a small waypoint heading gain 0.15 so the goal does not pull the vehicle
through an inner corner; derivative gains at 0.3·k_P (k_D = k_P kicks on noisy 1 Hz flow). Tuning
moved the balance gain from 3 to 1 (at 3 the 1 Hz loop weaves into the walls), the frontal
threshold η_eta,0 from 0.3 to 0.4 1/s (corridor EOF reads 0.2-0.3 1/s, which kept the frontal
term half on), η_wp,0 from 0.2 to 0.25 1/s, and the waypoint height gain from 0.5 to 0.3 1/s
(more clearance over a rising floor; back to 0.5 against PX4's cascade, with the lateral
centring: over the ramp's plateau the vehicle held 0.75 m above the goal, at the edge of its
acceptance sphere). The vertical balance gains reuse the horizontal scale, and
eq 15's climb-rate weighting is 1 s/m, not the paper's 1000 (which, with climb rate in m/s,
switches vertical balance off in practice). Limits are indoor values for a small multirotor.

The paper's own numbers are in the ``paper`` preset (``ofpilot/presets/paper.toml``); they are
tied to the paper's image size, frame rate and pixel sums, and do not port to these units.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class GuidanceConfig(BaseModel):
    """Gains, thresholds and limits of the hybrid law (eqs 14-32)."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    # --- rates and eqs 30-31 ---------------------------------------------------------------
    rate_hz: float = Field(
        1.0,
        gt=0,
        description="Guidance tick rate, Hz. The setpoint of eqs 30-31 looks one "
        "period (1/rate_hz, s) ahead.",
    )
    cruise_speed_m_s: float = Field(
        1.0, gt=0, description="Cruise speed, m/s: r_c of eq 30 (forward distance per second)."
    )
    start_ramp_s: float = Field(
        2.0,
        ge=0,
        description="From rest (the first tick after an engage or a hold) the cruise speed "
        "rises linearly to r_c over this time, s; the first tick asks for period/start_ramp_s "
        "of it (0 = at once, the paper).",
    )
    frontal_slowdown: float = Field(
        0.3,
        ge=0,
        le=1,
        description="Forward speed falls by this fraction of the cruise speed as the frontal "
        "weight σ_eta rises to 1: speed = cruise·(1 - frontal_slowdown·σ_eta) (0 = the paper's "
        "constant cruise). Measured with the vertical discount (docs/tuning.md).",
    )
    eta_per_speed: bool = Field(
        False,
        description="The EOF the weights and the frontal term use is scaled by cruise / "
        "measured forward speed (the latter at least half the cruise): the EOF is speed over "
        "distance, so a vehicle that slows (frontal_slowdown, the start ramp) still sees the "
        "wall as near as it is (off = the paper's η). With frontal_slowdown it is a loop of "
        "gain above 1 (slower, a larger EOF, slower still): through the daemon a noisy EOF "
        "latched the frontal turn on in open corridor (docs/realloop.md), so it stays off.",
    )
    lead_cross_gain: float = Field(
        3.0,
        ge=0,
        description="Setpoint lead across the decided heading: the re-projected setpoint "
        "moves by this gain x the measured sideways velocity x lookahead the other way, so an "
        "autopilot whose velocity lags a turn is asked for more (0 = none, the paper). Acts where "
        "setpoints are re-projected (link.reproject_setpoint, sim.reproject_setpoints).",
    )
    vertical_track_hold: bool = Field(
        True,
        description="Re-projected setpoints keep the tick's decided height instead of the "
        "current height plus the climb over the lookahead: the vertical setpoint does not "
        "follow the estimate's height noise at stream rate (off = the current height, capped "
        "at the decided one). Acts where setpoints are re-projected.",
    )
    lead_flow_sideslip: bool = Field(
        True,
        description="The lead's sideways velocity is where the flow says the vehicle goes "
        "(its own focus of expansion, flow.foe_source = 'flow': the reported forward speed x "
        "tan(sideslip), the mean of the samples of the last lead_flow_window_s) instead of the "
        "reported one, which misses a drift the autopilot's estimate does not see (PX4 SIH: "
        "0.17 m/s SD); the reported velocity where no sample has one (off = always the "
        "reported velocity).",
    )
    lead_flow_window_s: float = Field(
        0.5, gt=0, description="The samples whose sideslip the lead averages, s back."
    )
    lead_along_gain: float = Field(
        2.0,
        ge=0,
        description="Setpoint lead along the decided heading: the re-projected setpoint moves "
        "by this gain x (commanded speed - measured forward speed) x lookahead (0 = none).",
    )
    lead_max_m: float = Field(
        0.5,
        ge=0,
        description="Largest setpoint lead (across and along together), m: the lead "
        "compensates a lag, it must not become a step the autopilot answers with a hard tilt.",
    )
    track_hold: bool = Field(
        True,
        description="Re-projected setpoints stay on the tick's track (the line through its "
        "setpoint along the decided heading) instead of starting from the current position: "
        "a sideways drift becomes a position error the autopilot's position loop corrects. "
        "Acts where setpoints are re-projected (link.reproject_setpoint, "
        "sim.reproject_setpoints).",
    )
    setpoint_anchor: Literal["pose", "path", "track"] = Field(
        "track",
        description="Where eq 30 starts each new setpoint: 'pose' = the current position P_c "
        "(the paper); 'path' = the previous setpoint; 'track' = P_c moved track_pull of the way "
        "back across to the previous setpoint's track (the line through it along its heading). "
        "'path' and 'track' act while the vehicle is within setpoint_leash_m of the previous "
        "setpoint. An autopilot's hold error (PX4 SIH: ~0.3 m, wandering over seconds) then "
        "stays an error around the path instead of being added to it at every tick, where it "
        "walks the vehicle into a side wall; 'path' also holds back the along-track lag and "
        "starts every turn from where the vehicle has not reached yet (docs/tuning.md).",
    )
    track_pull: float = Field(
        0.3,
        ge=0,
        le=1,
        description="With setpoint_anchor = 'track': the share of the cross-track offset from "
        "the previous setpoint's track that eq 30 takes out (0 = the pose, 1 = onto the track).",
    )
    heading_leash_rad: float = Field(
        0.0,
        ge=0,
        description="Eq 31's heading turns from the previous decided heading instead of the "
        "measured one while the vehicle is within this of it, rad: an autopilot whose yaw lags "
        "still turns at the decided rate (0 = off, the paper).",
    )
    setpoint_leash_m: float = Field(
        2.5,
        gt=0,
        description="With setpoint_anchor = 'path' or 'track': farther than this from the "
        "previous setpoint, m, the next one starts from the current position again.",
    )

    # --- horizontal balance, eq 14 -----------------------------------------------------------
    k_p_rl: float = Field(
        2.0,
        ge=0,
        description="Eq 14 k_P,rl: yaw rate per e_rl = M_left - M_right, "
        "(rad/s)/(rad/s), dimensionless.",
    )
    k_d_rl: float = Field(
        0.3, ge=0, description="Eq 14 k_D,rl: yaw rate per d(e_rl)/dt, (rad/s)/(rad/s^2) = s."
    )
    k_center_m: float = Field(
        1.0,
        ge=0,
        description="Lateral centring (beyond the paper): the setpoint moves across the decided "
        "heading, away from the side with more flow, by this x σ_rl x (M_left - M_right) / "
        "(M_left + M_right), m. In a corridor that ratio is the offset from its centre over "
        "its half-width, whatever the speed; a sideways drift the yaw of eq 14 corrects only "
        "ticks later is taken out where it is (0 = off, the paper).",
    )
    max_center_step_m: float = Field(
        0.5, gt=0, description="Largest lateral centring step per tick, m."
    )

    # --- vertical balance, eqs 15-16 ---------------------------------------------------------
    vertical_balance: bool = Field(
        True, description="Switch: vertical balance (eqs 15-16) adds to the climb rate."
    )
    k_p_m_s_m: float = Field(
        1.0,
        ge=0,
        description="Eq 15 k_P,m: weighting of the measured |climb rate| that damps "
        "e_ud, s/m (paper: 1000, which switches vertical balance off at m/s scales).",
    )
    k_p_ud: float = Field(
        3.0,
        ge=0,
        description="Eq 16 k_P,ud: climb rate per e_m,ud (M_down - M_up damped), "
        "(m/s)/(rad/s) = m/rad.",
    )
    k_d_ud: float = Field(
        0.9, ge=0, description="Eq 16 k_D,ud: climb rate per d(e_m,ud)/dt, (m/s)/(rad/s^2)."
    )

    # --- frontal avoidance, eqs 19-20 and 32 --------------------------------------------------
    k_p_eta: float = Field(
        1.5, ge=0, description="Eq 19 k_P,eta: yaw rate per η_sum, (rad/s)/(1/s) = rad."
    )
    k_d_eta: float = Field(
        0.45, ge=0, description="Eq 19 k_D,eta: yaw rate per d(η_sum)/dt, (rad/s)/(1/s^2) = rad·s."
    )
    yaw_rate_compensator: bool = Field(
        True,
        description="Switch: eq 32 yaw-rate compensator k_psi·(measured yaw rate) in the "
        "frontal term.",
    )
    k_psi: float = Field(
        -0.3,
        le=0,
        description="Eq 32 k_psi (negative): frontal yaw rate per measured yaw rate, "
        "(rad/s)/(rad/s), dimensionless. The paper gives no value.",
    )
    eta_direction_deadband_1_s: float = Field(
        0.01,
        ge=0,
        description="Frontal turn direction: |η_left - η_right| at or below this "
        "keeps the previous direction instead of flipping on noise, 1/s.",
    )
    frontal_latch: bool = Field(
        True,
        description="Switch: the frontal turn direction chosen when η_sum rises past "
        "eta_eta0_1_s is kept while it stays there (off = re-chosen every tick, the paper).",
    )
    onset_tick: bool = Field(
        True,
        description="Beyond the paper: when each of the newest onset_samples flow samples "
        "turns (its turning EOF reaches eta_eta0_1_s) and the previous tick did not, guidance "
        "ticks at once on those samples and its 1/rate_hz period restarts there: the frontal "
        "turn starts where the flow first sees the wall, not up to a period later (lockstep, "
        "160 seeds: L 69 -> 83 %, T 79 -> 84 %; docs/tuning.md). Off = ticks at 1/rate_hz "
        "only, the paper.",
    )
    onset_samples: int = Field(
        3, ge=1, description="Consecutive turning flow samples that make an onset tick."
    )
    onset_min_interval_s: float = Field(
        0.3, ge=0, description="Least time after a tick before an onset tick, s."
    )
    frontal_tie_fraction: float = Field(
        0.2,
        ge=0,
        le=1,
        description="When |η_left - η_right| is below this fraction of η_sum the EOF cannot "
        "tell the sides apart (a wall square ahead): the frontal turn goes to the side of the "
        "active waypoint instead (0 = off, the paper's sign of the difference).",
    )
    frontal_vertical_discount: float = Field(
        1.0,
        ge=0,
        le=1,
        description="Beyond the paper: the EOF that turns the vehicle (the weights of the yaw "
        "blend, the frontal turn and its trigger) is η_sum x (1 - d x a), a = |η_down - η_up| "
        "/ (|η_down| + |η_up|) the vertical window's asymmetry of expansion. A wall ahead expands "
        "both halves alike (a = 0); a rising floor or a beam expands one (a -> 1), which the "
        "frontal climb answers, not a turn. The frontal climb keeps the whole η_sum "
        "(0 = off, the paper). With frontal_slowdown 0.3, on PX4's model over 160 seeds per "
        "map, the ramp went from 76.5 to 95.5 % and the complex map from 66.5 to 77 % "
        "(docs/tuning.md).",
    )
    frontal_vertical_deadband: float = Field(
        0.05,
        ge=0,
        lt=1,
        description="The asymmetry a below which frontal_vertical_discount does nothing: the "
        "discount uses (a - a0) / (1 - a0). 0.25 before: the top of the ramp (a ~0.2, the "
        "plateau nearer than the ceiling) then turned the vehicle into a side wall instead of "
        "climbing. 0.05 against 0.25, lockstep on PX4's model over 320 seeds per map: ramp "
        "+8 flights, complex +7, L -4, T -1; through the daemon against PX4 SIH (20 flights "
        "per map) L / T / ramp / complex 80 / 75 / 95 / 80 -> 90 / 100 / 95 / 95 %.",
    )
    default_turn: Literal["right", "left"] = Field(
        "right",
        description="Frontal turn direction when there is no previous direction and the "
        "EOF difference is inside the deadband (a wall straight ahead).",
    )

    frontal_climb: Literal["off", "weighted", "always"] = Field(
        "weighted",
        description="Beyond the paper: climb away from the half of the vertical window with "
        "more expansion (an obstacle ahead below -- a rising floor, a beam to pass over -- "
        "or above), at k_p_eta_ud x (η_down - η_up): 'weighted' by σ_eta (only where the "
        "EOF ahead is high), 'always' unweighted as the balance, 'off' (the paper). On PX4's "
        "model over 40 runs 'weighted' took the ramp from 57 to 80 % and the complex map "
        "from 48 to 75 % (docs/realloop.md).",
    )
    k_p_eta_ud: float = Field(
        2.0,
        ge=0,
        description="Climb rate per η_down - η_up of the vertical window, (m/s)/(1/s) = m.",
    )
    frontal_climb_min_weight: float = Field(
        0.5,
        ge=0,
        le=1,
        description="With frontal_climb = 'weighted': the weight of the climb is at least this, "
        "max(σ_eta, w) (0 = σ_eta alone). A beam 0.2 m below the flight height looms in the "
        "lower half long before the whole window's EOF raises σ_eta: weighted by σ_eta alone "
        "the climb came too late (docs/tuning.md).",
    )

    # --- waypoint guidance, eqs 21-24 ---------------------------------------------------------
    k_p_wp_psi: float = Field(
        0.1, ge=0, description="Eq 21 k_P,wp,psi: yaw rate per heading error, (rad/s)/rad = 1/s."
    )
    k_d_wp_psi: float = Field(
        0.045,
        ge=0,
        description="Eq 21 k_D,wp,psi: yaw rate per d(heading error)/dt, "
        "(rad/s)/(rad/s), dimensionless.",
    )
    k_p_wp_h: float = Field(
        0.5, ge=0, description="Eq 22 k_P,wp,h: climb rate per height error, (m/s)/m = 1/s."
    )
    k_d_wp_h: float = Field(
        0.09,
        ge=0,
        description="Eq 22 k_D,wp,h: climb rate per d(height error)/dt, "
        "(m/s)/(m/s), dimensionless.",
    )

    # --- sigmoid weights, eqs 25-27 -----------------------------------------------------------
    k_eta: float = Field(
        20.0, gt=0, description="Eqs 25-26 slope k_eta of σ_rl/σ_eta, per (1/s) of η_sum, i.e. s."
    )
    eta_eta0_1_s: float = Field(
        0.35, ge=0, description="Eqs 25-26 threshold η_eta,0: η_sum where σ_rl = σ_eta = 1/2, 1/s."
    )
    k_wp: float = Field(
        20.0, gt=0, description="Eq 27 slope k_wp of σ_wp, per (1/s) of η_sum, i.e. s."
    )
    eta_wp0_1_s: float = Field(
        0.25, ge=0, description="Eq 27 threshold η_wp,0: η_sum where σ_wp = 1/2, 1/s."
    )

    # --- derivatives ---------------------------------------------------------------------------
    derivative_time_constant_s: float = Field(
        1.0,
        ge=0,
        description="Every PD derivative is a finite difference over the measured "
        "time between ticks, then a first-order low-pass with this time constant, s (0 = none).",
    )
    max_tick_gap_s: float = Field(
        3.0,
        gt=0,
        description="Ticks further apart than this start the derivatives afresh "
        "(no derivative term on that tick), s.",
    )

    # --- input gates ---------------------------------------------------------------------------
    max_sample_age_s: float = Field(
        1.5,
        gt=0,
        description="Flow samples whose newer frame is older than this at the tick "
        "are stale and left out, s.",
    )
    min_quality: float = Field(
        0.0,
        ge=0,
        le=1,
        description="Flow samples with quality below this (0..1) are left out "
        "(0 = gate off until the flow's quality figure is characterised).",
    )
    texture_gate: bool = Field(
        True,
        description="Switch: hold when the horizontal window's textured fraction is below "
        "min_texture_fraction; vertical balance pauses when the vertical window's is.",
    )
    min_texture_fraction: float = Field(
        0.1,
        ge=0,
        le=1,
        description="Texture gate: least fraction (0..1) of a half-window's "
        "pixels with gradient energy (mean over the tick's samples; min of the two halves).",
    )
    max_vehicle_state_age_s: float = Field(
        0.5, gt=0, description="A vehicle state older than this at the tick is stale: hold, s."
    )

    # --- limits ---------------------------------------------------------------------------------
    max_yaw_rate_rad_s: float = Field(
        1.0, gt=0, description="Commanded yaw rate limit (both directions), rad/s."
    )
    max_climb_rate_m_s: float = Field(0.5, gt=0, description="Commanded climb rate limit, m/s.")
    max_descent_rate_m_s: float = Field(
        0.5, gt=0, description="Commanded descent rate limit (a positive number), m/s."
    )
    min_altitude_m: float = Field(
        -1.0,
        description="Altitude band floor: least setpoint altitude above the origin "
        "(the pose at engage), m; negative = below the engage height.",
    )
    max_altitude_m: float = Field(
        3.0, description="Altitude band ceiling: greatest setpoint altitude above the origin, m."
    )

    @model_validator(mode="after")
    def _band_is_ordered(self) -> GuidanceConfig:
        if not self.min_altitude_m < self.max_altitude_m:
            raise ValueError(
                f"min_altitude_m ({self.min_altitude_m}) must be below max_altitude_m "
                f"({self.max_altitude_m})"
            )
        return self

    @property
    def period_s(self) -> float:
        """Guidance period 1/rate_hz, s: the dt of eqs 30-31."""
        return 1.0 / self.rate_hz
