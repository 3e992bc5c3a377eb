"""The names of ``Command.terms`` / ``Hold.terms``: every intermediate quantity of a tick.

A ``Command`` carries every name below; a ``Hold`` carries those computed before the decision
to hold (always ``waypoint_index``; the ``n_samples*`` counts once the samples were looked at;
the aggregated flow figures once there were any). Every value is a finite float; flags are
0.0 / 1.0, counts and indices whole numbers. The names are stable: the recorder logs them and
the simulator's tuning reads them.
"""

from __future__ import annotations

TERMS: dict[str, str] = {
    # route
    "waypoint_index": "Index of the active waypoint in the route; -1 when there is none.",
    # aggregation (ofpilot.guidance.aggregate)
    "n_samples": "Flow samples handed to the tick.",
    "n_samples_used": "Samples that entered the mean (valid, finite, fresh, quality >= gate).",
    "n_samples_invalid": "Samples left out because the flow step marked them invalid.",
    "n_samples_non_finite": "Samples left out for NaN/inf.",
    "n_samples_stale": "Samples left out as older than max_sample_age_s.",
    "n_samples_low_quality": "Samples left out for quality below min_quality.",
    "m_left_rad_s": "Mean M_left, horizontal window left half, rad/s.",
    "m_right_rad_s": "Mean M_right, horizontal window right half, rad/s.",
    "m_up_rad_s": "Mean M_up, vertical window upper half, rad/s.",
    "m_down_rad_s": "Mean M_down, vertical window lower half, rad/s.",
    "eta_left_1_s": "Mean EOF of the horizontal window's left half, 1/s.",
    "eta_right_1_s": "Mean EOF of the horizontal window's right half, 1/s.",
    "eta_sum_1_s": "Mean EOF η_sum over the horizontal window (eq 20), 1/s.",
    "eta_up_1_s": "Mean EOF of the vertical window's upper half, 1/s.",
    "eta_down_1_s": "Mean EOF of the vertical window's lower half, 1/s.",
    "texture_left": "Mean textured fraction of the left half, 0..1.",
    "texture_right": "Mean textured fraction of the right half, 0..1.",
    "texture_up": "Mean textured fraction of the upper half, 0..1.",
    "texture_down": "Mean textured fraction of the lower half, 0..1.",
    "quality": "Mean flow quality of the used samples, 0..1.",
    "flow_age_s": "Age of the newest used sample at the tick, s.",
    "texture_horizontal_min": "min(texture_left, texture_right): what the texture gate tests.",
    "texture_vertical_min": "min(texture_up, texture_down): gates vertical balance.",
    # derivatives
    "dt_s": "Measured time since the previous tick, s; 0 when the derivatives start afresh.",
    "derivative_active": "1 when derivatives had a previous tick to difference against.",
    # horizontal balance, eq 14
    "e_rl_rad_s": "e_rl = M_left - M_right, rad/s (positive: more flow left, turn right).",
    "e_rl_dot_rad_s2": "Filtered d(e_rl)/dt, rad/s^2.",
    "yaw_rate_balance_rad_s": "Eq 14 horizontal balance yaw rate, rad/s (positive = right).",
    # vertical balance, eqs 15-16
    "e_ud_rad_s": "e_ud = M_down - M_up, rad/s (positive: more flow below, climb).",
    "e_m_ud_rad_s": "Eq 15 climb-rate-damped e_m,ud, rad/s.",
    "e_m_ud_dot_rad_s2": "Filtered d(e_m,ud)/dt, rad/s^2.",
    "climb_rate_balance_m_s": "Eq 16 vertical balance climb rate, m/s (0 when inactive).",
    "vertical_balance_active": "1 when vertical balance is on and its window passes the gate.",
    # frontal avoidance, eqs 19-20, 32
    "e_eta_1_s": "e_eta = η_left - η_right, 1/s (positive: more expansion left, turn right).",
    "eta_vertical_asymmetry": "|η_down - η_up| / (|η_down| + |η_up|) of the vertical window, "
    "in [0, 1] (0 for a bare one).",
    "eta_turn_1_s": "The EOF that turns the vehicle: η_sum x (1 - "
    "guidance.frontal_vertical_discount x the asymmetry), 1/s.",
    "e_eta_ud_1_s": "e_eta,ud = η_down - η_up, 1/s (positive: more expansion below, climb).",
    "climb_rate_frontal_m_s": "Frontal climb k_p_eta_ud·(σ_eta)·e_eta,ud, m/s (0 when off).",
    "eta_sum_dot_1_s2": "Filtered d(η_sum)/dt, 1/s^2.",
    "turn_direction": "Frontal turn direction: +1 right, -1 left (sign of eq 19).",
    "yaw_rate_compensation_rad_s": "Eq 32 compensator k_psi·(measured yaw rate), rad/s.",
    "yaw_rate_frontal_rad_s": "Eq 19/32 frontal avoidance yaw rate, rad/s.",
    # waypoint guidance, eqs 21-24
    "waypoint_bearing_rad": "Bearing ψ_wp to the active waypoint, clockwise from north, rad.",
    "waypoint_distance_m": "3-D distance to the active waypoint, m (0 with none).",
    "e_psi_rad": "Eq 23 heading error ψ_wp - ψ_c wrapped to (-pi, pi], rad.",
    "e_psi_dot_rad_s": "Filtered d(e_psi)/dt, rad/s.",
    "yaw_rate_waypoint_rad_s": "Eq 21 waypoint yaw rate, rad/s.",
    "e_h_m": "Eq 24 height error h_wp - h_c, m (positive: waypoint above).",
    "e_h_dot_m_s": "Filtered d(e_h)/dt, m/s.",
    "climb_rate_waypoint_m_s": "Eq 22 waypoint climb rate, m/s.",
    # weights, eqs 25-27
    "sigma_rl": "Eq 25 balance weight, 0..1.",
    "sigma_eta": "Eq 26 frontal avoidance weight, 0..1 (sigma_rl + sigma_eta = 1).",
    "sigma_wp": "Eq 27 waypoint weight, 0..1.",
    # outputs, eqs 28-31
    "yaw_rate_blend_rad_s": "Eq 28 blended yaw rate before the limit, rad/s.",
    "yaw_rate_cmd_rad_s": "Commanded yaw rate after the limit, rad/s.",
    "climb_rate_sum_m_s": "Eq 29 climb rate before the limits, m/s.",
    "climb_rate_cmd_m_s": "Commanded climb rate after rate and altitude-band limits, m/s.",
    "yaw_rate_measured_rad_s": "Measured yaw rate from telemetry, rad/s.",
    "climb_rate_measured_m_s": "Measured climb rate from telemetry, m/s.",
    "altitude_m": "Vehicle altitude above the origin, m.",
    "altitude_setpoint_m": "Setpoint altitude above the origin, m.",
    "heading_setpoint_rad": "Eq 31 heading setpoint ψ_d, wrapped to (-pi, pi], rad.",
    "lead_cross_gain": "guidance.lead_cross_gain, for the re-projection of this command.",
    "lead_along_gain": "guidance.lead_along_gain, for the re-projection of this command.",
    "lead_max_m": "guidance.lead_max_m, for the re-projection of this command.",
    "vertical_track_hold": "1 when re-projections of this command keep its decided height "
    "(guidance.vertical_track_hold), 0 when they start from the current height.",
    "lead_flow_sideslip": "1 when the re-projections' lead takes the sideways velocity from "
    "the flow's sideslip (guidance.lead_flow_sideslip), 0 from the reported velocity.",
    "lead_flow_window_s": "guidance.lead_flow_window_s, for the re-projection of this command.",
    "track_hold": "1 when re-projections of this command stay on its track "
    "(guidance.track_hold), 0 when they start from the current position.",
    "period_s": "The dt of eqs 30-31 (one guidance period), s.",
    "speed_cmd_m_s": "Forward speed of the eq 30 step: cruise, less the frontal slow-down, m/s.",
    "anchored_on_path": "1 when eq 30 started from the previous setpoint "
    "(guidance.setpoint_anchor = 'path'), 0 when from the current position.",
    "track_pull_m": "How far eq 30's start moved from the current position back toward the "
    "previous setpoint's track (guidance.setpoint_anchor = 'track'), m.",
    "eta_speed_scale": "Factor on the EOF for the speed (guidance.eta_per_speed; 1 when off).",
    "center_step_m": "Lateral centring step across the decided heading (guidance.k_center_m), "
    "m, positive to the right.",
}
"""Every term name, with its meaning and unit."""
