"""Optical flow core: Horn-Schunck, windows, EOF, derotation. Pure: no I/O, no clocks."""

from ofpilot.flow.config import FlowConfig
from ofpilot.flow.derotation import camera_rates_rad_s, rotational_flow_px_s
from ofpilot.flow.dis import dis_flow
from ofpilot.flow.frames import prepare_frame
from ofpilot.flow.hs import horn_schunck, horn_schunck_pyramid
from ofpilot.flow.reference import horn_schunck_numpy
from ofpilot.flow.sample import FlowEstimator, flow_sample
from ofpilot.flow.windows import Windows, windows_for

__all__ = [
    "FlowConfig",
    "FlowEstimator",
    "Windows",
    "camera_rates_rad_s",
    "dis_flow",
    "flow_sample",
    "horn_schunck",
    "horn_schunck_numpy",
    "horn_schunck_pyramid",
    "prepare_frame",
    "rotational_flow_px_s",
    "windows_for",
]
