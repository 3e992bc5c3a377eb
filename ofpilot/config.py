"""The one configuration object: TOML file + ``OFPILOT_*`` environment, validated by pydantic.

Built once in ``main`` and passed down; nothing reads it at import time. Environment variables
override the file, nested with a double underscore: ``OFPILOT_FLOW__ALPHA=10``.
"""

from __future__ import annotations

import codecs
import importlib.util
import os
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from pydantic_settings import BaseSettings, PydanticBaseSettingsSource, SettingsConfigDict

from ofpilot.camera.config import CameraConfig
from ofpilot.daemon.config import DaemonConfig
from ofpilot.errors import ConfigError
from ofpilot.flow.config import FlowConfig
from ofpilot.guidance.config import GuidanceConfig
from ofpilot.link.config import LinkConfig
from ofpilot.pose.config import PoseConfig
from ofpilot.record.config import RecordConfig

ENV_PREFIX = "OFPILOT_"
_NAMES_ITS_FIELD = re.compile(r"^[a-z_]+(\.[a-z_]+)+: ")


class OfpilotConfig(BaseModel):
    """Every setting of ofpilot, one section per module."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    camera: CameraConfig = Field(default_factory=CameraConfig)
    flow: FlowConfig = Field(default_factory=FlowConfig)
    guidance: GuidanceConfig = Field(default_factory=GuidanceConfig)
    link: LinkConfig = Field(default_factory=LinkConfig)
    record: RecordConfig = Field(default_factory=RecordConfig)
    daemon: DaemonConfig = Field(default_factory=DaemonConfig)
    pose: PoseConfig = Field(default_factory=PoseConfig)

    @model_validator(mode="after")
    def _pose_fits_autopilot(self) -> OfpilotConfig:
        """What the pose relay needs of the autopilot, checked before anything connects
        (with ``autopilot = "auto"`` it may turn out to be ArduPilot)."""
        pose, kind = self.pose, self.link.autopilot
        if not pose.enabled:
            return self
        if kind == "ardupilot" and pose.message == "odometry":
            raise ValueError(
                "pose.message: ArduPilot fuses ODOMETRY's velocity as well and the relay sends "
                "none: use 'vision_position_estimate' (or 'auto')"
            )
        if pose.source == "autopilot-truth" and self.link.backend != "pymavlink":
            raise ValueError(
                "link.backend: pose.source 'autopilot-truth' sends the autopilot its origin, "
                "which only the 'pymavlink' backend does: set link.backend = 'pymavlink'"
            )
        if kind != "px4" and pose.origin is None:
            raise ValueError(
                "pose.origin_latitude_deg: ArduPilot flies on external pose only with an EKF "
                "origin: set [pose] origin_latitude_deg and origin_longitude_deg (any point "
                "works indoors; your site gives the right magnetic declination), or set "
                "link.autopilot = 'px4'"
            )
        return self


class _EnvOverlay(BaseSettings, OfpilotConfig):
    """``OfpilotConfig`` read from keyword arguments (the file) with the environment on top."""

    model_config = SettingsConfigDict(
        env_prefix=ENV_PREFIX, env_nested_delimiter="__", extra="forbid", frozen=True
    )

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        return (env_settings, init_settings)


def format_validation_error(err: ValidationError, *, origin: str, prefix: str = "") -> str:
    """One line per offending field: ``origin: flow.alpha: Input should be greater than 0``;
    ``prefix`` names the section a sub-model was validated as."""
    lines = []
    for e in err.errors():
        loc = ".".join([*([prefix] if prefix else []), *(str(p) for p in e["loc"])]) or "(root)"
        msg = e["msg"].removeprefix("Value error, ")
        if loc == "(root)" and _NAMES_ITS_FIELD.match(msg):
            # A check across sections names its own field; the input is the whole file.
            lines.append(f"{origin}: {msg}")
            continue
        got = repr(e.get("input"))
        if len(got) > 60:
            got = got[:57] + "..."
        lines.append(f"{origin}: {loc}: {msg} (got {got})")
    return "\n".join(lines)


def merge_tables(base: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``overrides`` laid over it, table by table (TOML semantics); new dict."""
    out = dict(base)
    for k, v in overrides.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = merge_tables(out[k], v)
        else:
            out[k] = v
    return out


def read_toml(path: Path | str, *, error: type[Exception] = ConfigError) -> dict[str, Any]:
    """A TOML file as a dict; ``error`` (``ConfigError`` by default) names the file when it is
    missing, a directory, unreadable, not UTF-8 text (binary, UTF-16) or not valid TOML."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise error(f"{p}: config file not found") from None
    except IsADirectoryError:
        raise error(f"{p}: is a directory, not a config file") from None
    except OSError as e:
        raise error(f"{p}: cannot read config file: {e.strerror or e}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise error(f"{p}: {_not_utf8(raw, e)}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise error(f"{p}: not valid TOML: {e}") from None


def _not_utf8(raw: bytes, err: UnicodeDecodeError) -> str:
    """Why bytes that are not UTF-8 cannot be a config file (TOML is UTF-8 only)."""
    if raw.startswith((codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE)):
        return "UTF-16 text; a TOML file must be UTF-8 (save it again as UTF-8)"
    return (
        f"not UTF-8 text (byte 0x{raw[err.start]:02x} at offset {err.start}): a binary file? "
        "a TOML file must be UTF-8 text"
    )


def load_config(path: Path | str | None = None, *, use_environment: bool = True) -> OfpilotConfig:
    """Read, merge and validate the configuration; raise ``ConfigError`` naming every bad field.

    With ``use_environment`` the ``OFPILOT_*`` variables of ``os.environ`` override the file.
    A ``sim:WORLD`` camera's world is the simulator's to check (``ofpilot.sim.world``).
    """
    data: dict[str, Any] = {}
    origin = "defaults"
    if path is not None:
        origin = str(path)
        data = read_toml(path)
    try:
        if use_environment:
            config = OfpilotConfig.model_validate(_EnvOverlay(**data).model_dump())
        else:
            config = OfpilotConfig.model_validate(data)
    except ValidationError as e:
        raise ConfigError(format_validation_error(e, origin=origin)) from None
    if (problem := _capture_path_problem(config.camera.source)) is not None:
        raise ConfigError(f"{origin}: camera.source: {problem} (got {config.camera.source!r})")
    if config.pose.source == "motioncapture" and importlib.util.find_spec("motioncapture") is None:
        raise ConfigError(
            f"{origin}: pose.source: 'motioncapture' needs the motioncapture package, which is "
            "not installed (pip install 'ofpilot[mocap]')"
        )
    return config


def _capture_path_problem(source: str) -> str | None:
    """Why a camera source that names a video file (not a device index or path, a URL, a
    GStreamer pipeline or ``sim:``) cannot be read (None: it can, or it names no file).
    Checked here so that a wrong path fails validation, not the daemon after it has connected
    to the vehicle. Devices are the vehicle's: ``ofpilot config`` may validate a vehicle's
    file elsewhere, so the daemon checks them when it starts (``camera_device_problem``)."""
    if source.isdigit() or source.startswith(("sim:", "/dev/")) or "://" in source or "!" in source:
        return None
    path = Path(source)
    if not path.exists():
        return "no such video file"
    if path.is_dir():
        return "a directory, not a video file"
    if not os.access(path, os.R_OK):
        return "the video file is not readable by this user"
    return None


def camera_device_problem(source: str) -> str | None:
    """Why a camera device path (``/dev/...``) cannot be opened here (None: it can, or the
    source is no device path): the daemon asks before it connects to the vehicle."""
    if not source.startswith("/dev/"):
        return None
    if not os.path.exists(source):
        return f"camera.source: no such device {source!r} (is the camera plugged in?)"
    if not os.access(source, os.R_OK | os.W_OK):
        return (
            f"camera.source: {source!r} is not readable by this user "
            "(add the user to the 'video' group)"
        )
    return None
