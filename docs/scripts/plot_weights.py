"""Plot the sigmoid weights σ_rl, σ_eta, σ_wp against η_sum (eqs 25-27; the paper's Figure 6).

Two panels: ofpilot's default configuration (EOF as window-mean inverse time-to-contact, 1/s)
and the paper's own numbers (the ``paper`` preset; its EOF is a pixel sum, unitless there).
The curves come from ``ofpilot.guidance.sigmoid_weights``, the same function guidance runs.

Usage::

    .venv/bin/python docs/scripts/plot_weights.py            # writes docs/weights.png
    .venv/bin/python docs/scripts/plot_weights.py --out x.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ofpilot.guidance import GuidanceConfig, sigmoid_weights
from ofpilot.presets import guidance_preset

DEFAULT_OUT = Path(__file__).resolve().parents[1] / "weights.png"


def _panel(ax: plt.Axes, cfg: GuidanceConfig, *, eta_max: float, title: str, unit: str) -> None:
    eta = np.linspace(0.0, eta_max, 801)
    w = [sigmoid_weights(eta_sum_1_s=float(x), config=cfg) for x in eta]
    ax.plot(eta, [v.sigma_rl for v in w], label=r"$\sigma_{rl}$ (balance)", color="tab:blue")
    ax.plot(eta, [v.sigma_eta for v in w], label=r"$\sigma_{eta}$ (frontal)", color="tab:red")
    ax.plot(
        eta, [v.sigma_wp for v in w], "--", label=r"$\sigma_{wp}$ (waypoint)", color="tab:green"
    )
    for x in (cfg.eta_eta0_1_s, cfg.eta_wp0_1_s):
        ax.axvline(x, color="0.6", lw=0.8, ls=":")
    title += rf"  ($\eta_{{eta,0}}$ = {cfg.eta_eta0_1_s:g}, $\eta_{{wp,0}}$ = {cfg.eta_wp0_1_s:g})"
    ax.set(
        title=title,
        xlabel=rf"$\eta_{{sum}}$ [{unit}]",
        ylabel="weight",
        ylim=(-0.03, 1.03),
        xlim=(0.0, eta_max),
    )
    ax.grid(alpha=0.3)
    ax.legend(loc="center right", fontsize=8)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="PNG to write")
    args = parser.parse_args(argv)
    default = GuidanceConfig()
    paper = guidance_preset("paper")
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.8), constrained_layout=True)
    _panel(left, default, eta_max=1.0, title="ofpilot defaults (k = 20 s)", unit="1/s")
    _panel(right, paper, eta_max=5.0, title="paper, Figure 6 (k = 20)", unit="paper units")
    fig.suptitle(
        r"Sigmoid weights of the hybrid law (eqs 25-27);"
        r" $\sigma_{rl} + \sigma_{eta} = 1$",
        fontsize=10,
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=120)
    plt.close(fig)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
