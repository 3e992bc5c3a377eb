"""The docs script that draws the weights (Figure 6) still runs and writes a PNG."""

from __future__ import annotations

import runpy
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "docs" / "scripts" / "plot_weights.py"


def test_plot_weights_writes_a_png(tmp_path: Path) -> None:
    out = tmp_path / "w.png"
    main = runpy.run_path(str(SCRIPT))["main"]
    assert main(["--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
