"""Log lines read as words: no Python reprs of the enums the core uses for reasons."""

from __future__ import annotations

import pytest
import structlog

from ofpilot.guidance.aggregate import HoldReason
from ofpilot.logs import configure_logging
from ofpilot.sim.loop import Status


@pytest.mark.parametrize("json", [False, True])
def test_enum_fields_are_logged_as_their_values(
    json: bool, capsys: pytest.CaptureFixture[str]
) -> None:
    configure_logging(json=json)
    try:
        structlog.get_logger("t").info("guidance_hold", reason=HoldReason.NO_FLOW, end=Status.GOAL)
    finally:
        structlog.reset_defaults()
    err = capsys.readouterr().err
    assert "HoldReason" not in err
    assert "Status." not in err
    assert HoldReason.NO_FLOW.value in err
