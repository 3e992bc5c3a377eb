"""``ofpilot bench flow``: Horn-Schunck speed against its peers and the machine's roofline.

Everything runs on one core: the fast kernel is serial by design, OpenCV is set to one thread and
numba's thread pool to one. Times are the best of ``--repeats`` runs after a warm-up (compile and
cache effects excluded), in ms per frame pair.

Roofline of one HS iteration (eqs 9-10 as the fast kernel computes them, see
``ofpilot.flow._kernels``): per pixel it reads the three folded coefficients and the two fields
and writes the two fields (28 bytes of float32) and does 26 flops (18 for the two HS averages,
8 for the update). A single sweep per iteration that streams its arrays from memory cannot beat
``28 B / memory bandwidth``; no kernel can beat ``26 flop / flop rate``. ``roofline_ms`` is the
larger of the two, times pixels, times iterations. Temporal blocking runs several iterations per
sweep while the rows are in cache, so it is not bound by the single-sweep memory floor — it can
come in under ``roofline_ms``; ``compute_floor_ms`` is then the bound that matters.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np
from numba import njit

from ofpilot.bench.machine import cpu_name
from ofpilot.cpu import prefer_512_bit_vectors
from ofpilot.flow import _kernels
from ofpilot.flow.config import FlowConfig
from ofpilot.flow.dis import create_dis, dis_flow
from ofpilot.flow.frames import prepare_frame
from ofpilot.flow.hs import horn_schunck
from ofpilot.flow.reference import horn_schunck_numpy
from ofpilot.flow.sample import FlowEstimator
from ofpilot.flow.undistort import undistort, undistortion_maps
from ofpilot.messages import CameraIntrinsics

BYTES_PER_PX_ITER = 28
FLOPS_PER_PX_ITER = 26
DEFAULT_SIZES = "160x120,320x240,640x480"
WEBCAM_DISTORTION = (-0.32, 0.11, 0.0008, -0.0006, 0.0)
"""A strong webcam barrel (k1 k2 p1 p2 k3): the remap costs the same for any coefficients."""


def _sig(x: float, digits: int = 4) -> float:
    """``x`` to ``digits`` significant figures (figures, not noise, in the output)."""
    return float(f"{x:.{digits}g}")


def _best_ms(fn: Callable[[], object], repeats: int) -> float:
    fn()  # warm-up: compilation, caches, allocator
    best = float("inf")
    for _ in range(max(repeats, 1)):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def measure_bandwidth_gb_s(*, megabytes: int = 256, repeats: int = 5) -> float:
    """Sustained copy bandwidth (bytes read + bytes written per second) of a large NumPy copy."""
    src = np.ones(megabytes * (1 << 20) // 4, np.float32)
    dst = np.empty_like(src)
    ms = _best_ms(lambda: np.copyto(dst, src), repeats)
    return 2.0 * src.nbytes / (ms * 1e-3) / 1e9


@njit(cache=True, fastmath=False)
def _mul_add_chains(x: np.ndarray, reps: int) -> None:  # pragma: no cover - compiled
    a = np.float32(0.999)
    b = np.float32(0.001)
    for _ in range(reps):
        for i in range(x.shape[0]):
            y = x[i]
            for _k in range(8):
                y = y * a + b
            x[i] = y


def measure_flop_rate_gflops(*, repeats: int = 3) -> float:
    """Float32 multiply + add rate of numba-vectorised code (no FMA, as the kernel is compiled:
    fastmath off; the same vector width as the kernel), L1-resident data, one core."""
    x = np.ones(4096, np.float32)
    reps = 4000
    ms = _best_ms(lambda: _mul_add_chains(x, reps), repeats)
    return 16.0 * x.size * reps / (ms * 1e-3) / 1e9


def _texture_pair(width_px: int, height_px: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    n = cv2.GaussianBlur(rng.standard_normal((height_px, width_px)).astype(np.float32), (0, 0), 2)
    img = np.clip((n - n.mean()) / n.std() * 40 + 128, 0, 255).astype(np.float32)
    x, y = np.meshgrid(
        np.arange(width_px, dtype=np.float32), np.arange(height_px, dtype=np.float32)
    )
    curr = cv2.remap(img, x - 0.7, y - 0.3, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    return np.rint(img).astype(np.uint8), np.rint(curr).astype(np.uint8)


def bench_size(
    width_px: int,
    height_px: int,
    *,
    iterations: int,
    repeats: int,
    peer_repeats: int,
    bandwidth_gb_s: float,
    flop_rate_gflops: float,
) -> dict[str, Any]:
    """Every figure of one image size."""
    prev, curr = _texture_pair(width_px, height_px)
    alpha = 8.0
    fast_ms = _best_ms(
        lambda: horn_schunck(prev, curr, alpha=alpha, iterations=iterations), repeats
    )
    second_order_ms = _best_ms(
        lambda: horn_schunck(
            prev, curr, alpha=alpha, iterations=iterations, second_order_data_term=True
        ),
        repeats,
    )
    # the two kernels the default picks between: whole-image single sweeps and 16 iterations
    # per sweep (temporal blocking); bit-identical results
    ix, iy, it = _kernels._gradients(prev.astype(np.float32), curr.astype(np.float32))
    coef = _kernels._coefficients(ix, iy, it, alpha * alpha)
    z = np.zeros(prev.shape, np.float32)
    single_ms = _best_ms(lambda: _kernels._iterate(coef, z, z, iterations, 1), repeats)
    blocked_ms = _best_ms(lambda: _kernels._iterate(coef, z, z, iterations, 16), repeats)
    numpy_ms = _best_ms(
        lambda: horn_schunck_numpy(prev, curr, alpha=alpha, iterations=iterations), peer_repeats
    )
    try:
        from pyoptflow import HornSchunck

        pyoptflow_ms: float | None = _best_ms(
            lambda: HornSchunck(prev, curr, alpha=alpha, Niter=iterations), peer_repeats
        )
    except ImportError:  # optional dev dependency
        pyoptflow_ms = None
    dis = create_dis()
    dis_ms = _best_ms(lambda: dis_flow(prev, curr, dis=dis), repeats)
    u, v = horn_schunck(prev, curr, alpha=alpha, iterations=iterations)
    ur, vr = horn_schunck_numpy(prev, curr, alpha=alpha, iterations=iterations)
    n = width_px * height_px * iterations
    memory_floor_ms = n * BYTES_PER_PX_ITER / (bandwidth_gb_s * 1e9) * 1e3
    compute_floor_ms = n * FLOPS_PER_PX_ITER / (flop_rate_gflops * 1e9) * 1e3
    roofline_ms = max(memory_floor_ms, compute_floor_ms)
    return {
        "fast_ms": _sig(fast_ms),
        "second_order_ms": _sig(second_order_ms),
        "second_order_vs_fast": _sig(second_order_ms / fast_ms),
        "numpy_ms": _sig(numpy_ms),
        "pyoptflow_ms": None if pyoptflow_ms is None else _sig(pyoptflow_ms),
        "dis_ms": _sig(dis_ms),
        "roofline_ms": _sig(roofline_ms),
        "fast_vs_numpy": _sig(numpy_ms / fast_ms),
        "fast_vs_pyoptflow": None if pyoptflow_ms is None else _sig(pyoptflow_ms / fast_ms),
        "max_abs_diff_px": float(max(np.abs(u - ur).max(), np.abs(v - vr).max())),
        "fast_vs_roofline": _sig(fast_ms / roofline_ms),
        "memory_floor_ms": _sig(memory_floor_ms),
        "compute_floor_ms": _sig(compute_floor_ms),
        "fast_vs_compute_floor": _sig(fast_ms / compute_floor_ms),
        "iterations_only_single_sweep_ms": _sig(single_ms),
        "iterations_only_blocked_ms": _sig(blocked_ms),
        "iterations": iterations,
    }


def bench_step(
    *, iterations: int, repeats: int, pyramid_levels: int | None = None
) -> dict[str, float]:
    """The whole flow step at 320x240: prepare a 640x480 BGR capture (gray, INTER_AREA) and
    ``FlowEstimator.update`` (derivatives, HS iterations, windows, EOF, texture), with the
    configured default pyramid or ``pyramid_levels`` (1: the paper's single scale)."""
    levels = {} if pyramid_levels is None else {"pyramid_levels": pyramid_levels}
    cfg = FlowConfig(width_px=320, height_px=240, iterations=iterations, derotate=True, **levels)
    k = CameraIntrinsics.from_hfov(width_px=640, height_px=480, hfov_rad=np.deg2rad(60.0))
    prev, curr = _texture_pair(640, 480)
    caps = [cv2.cvtColor(f, cv2.COLOR_GRAY2BGR) for f in (prev, curr)]
    est = FlowEstimator(cfg, k)
    state = {"i": 0}

    def step() -> None:
        i = state["i"]
        state["i"] = i + 1
        est.update(prepare_frame(caps[i % 2], config=cfg), t_s=0.125 * i)

    step()  # the first frame only primes the estimator
    step_ms = _best_ms(step, repeats)
    prep_ms = _best_ms(lambda: prepare_frame(caps[0], config=cfg), repeats)
    # Undistortion as the daemon runs it: maps built once for the processing size, one remap
    # of the resized frame inside prepare_frame.
    maps = undistortion_maps(
        intrinsics=k, distortion=WEBCAM_DISTORTION, width_px=cfg.width_px, height_px=cfg.height_px
    )
    resized = prepare_frame(caps[0], config=cfg)
    undistort_ms = _best_ms(lambda: undistort(resized, maps=maps), repeats)
    return {
        "step_ms": _sig(step_ms),
        "prepare_ms": _sig(prep_ms),
        "undistort_ms": _sig(undistort_ms),
        "undistort_vs_step": _sig(undistort_ms / step_ms),
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    cv2.setNumThreads(1)
    try:
        import numba

        numba.set_num_threads(1)
    except (ImportError, ValueError):  # pragma: no cover - numba without a threading layer
        pass
    bw = measure_bandwidth_gb_s(megabytes=args.bandwidth_mib)
    fl = measure_flop_rate_gflops()
    machine = {
        "cpu": cpu_name(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "opencv": cv2.__version__,
        "cores_used": 1,
        "cpu_count": os.cpu_count(),
        "bandwidth_gb_s": _sig(bw),
        "bandwidth_method": f"best of 5 np.copyto of {args.bandwidth_mib} MiB float32, "
        "read + write bytes",
        "flop_rate_gflops": _sig(fl),
        "flop_rate_method": "numba float32 multiply+add chains, L1-resident, no FMA, "
        f"{512 if prefer_512_bit_vectors() else 256}-bit vectors as the kernel",
        "vector_bits": 512 if prefer_512_bit_vectors() else 256,
        "bytes_per_px_iter": BYTES_PER_PX_ITER,
        "flops_per_px_iter": FLOPS_PER_PX_ITER,
    }
    sizes: dict[str, Any] = {}
    for token in args.sizes.split(","):
        w, h = (int(x) for x in token.lower().split("x"))
        sizes[f"{w}x{h}"] = bench_size(
            w,
            h,
            iterations=args.iterations,
            repeats=args.repeats,
            peer_repeats=args.peer_repeats,
            bandwidth_gb_s=bw,
            flop_rate_gflops=fl,
        )
    step = bench_step(iterations=args.iterations, repeats=args.repeats)
    single = bench_step(iterations=args.iterations, repeats=args.repeats, pyramid_levels=1)
    return {
        "machine": machine,
        "sizes": sizes,
        "step_ms_320x240": step["step_ms"],
        "step_prepare_ms_320x240": step["prepare_ms"],
        "step_pyramid_levels": FlowConfig().pyramid_levels,
        "step_single_scale_ms_320x240": single["step_ms"],
        "step_undistort_ms_320x240": step["undistort_ms"],
        "undistort_vs_step_320x240": step["undistort_vs_step"],
    }


def _print_table(res: dict[str, Any]) -> None:
    m = res["machine"]
    print(
        f"machine: {m['cpu']}, 1 core; copy bandwidth {m['bandwidth_gb_s']} GB/s, "
        f"mul+add rate {m['flop_rate_gflops']} GFLOP/s"
    )
    print(f"HS iteration needs {m['bytes_per_px_iter']} B and {m['flops_per_px_iter']} flop per px")
    cols = [
        ("fast_ms", "fast"),
        ("second_order_ms", "2nd order"),
        ("numpy_ms", "numpy"),
        ("pyoptflow_ms", "pyoptflow"),
        ("dis_ms", "DIS"),
        ("roofline_ms", "roofline"),
        ("compute_floor_ms", "compute"),
        ("fast_vs_numpy", "x numpy"),
        ("fast_vs_pyoptflow", "x pyopt"),
        ("fast_vs_roofline", "/roofline"),
        ("max_abs_diff_px", "max|d| px"),
    ]
    print(f"{'size':>9} " + " ".join(f"{t:>10}" for _, t in cols))
    for size, row in res["sizes"].items():
        cells = []
        for key, _ in cols:
            val = row[key]
            cells.append(f"{'-':>10}" if val is None else f"{val:>10.4g}")
        print(f"{size:>9} " + " ".join(cells))
    print(
        f"whole FlowSample step at 320x240 ({next(iter(res['sizes'].values()))['iterations']} "
        f"iterations, incl. {res['step_prepare_ms_320x240']} ms frame preparation): "
        f"{res['step_ms_320x240']} ms with the default {res['step_pyramid_levels']}-level "
        f"pyramid, {res['step_single_scale_ms_320x240']} ms single scale"
    )
    print(
        f"lens undistortion at 320x240 (cv2.remap, maps computed once): "
        f"{res['step_undistort_ms_320x240']} ms per frame, "
        f"{res['undistort_vs_step_320x240']:.2%} of that step"
    )


def _main(args: argparse.Namespace) -> int:
    res = run(args)
    if args.json:
        print(json.dumps(res))
    else:
        _print_table(res)
    return 0


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "flow",
        help="Horn-Schunck speed vs NumPy, pyoptflow, DIS and the roofline",
        description="Time the fast Horn-Schunck kernel, the NumPy reference, pyoptflow and "
        "OpenCV DIS (ultrafast) on one core, with the machine's memory bandwidth and flop rate "
        "and the whole FlowSample step at 320x240 with the cost of lens undistortion beside it. "
        "Figures, not a pass/fail test.",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--sizes", default=DEFAULT_SIZES, help=f"comma-separated WxH (default {DEFAULT_SIZES})"
    )
    p.add_argument("--iterations", type=int, default=100, help="HS iterations (default 100)")
    p.add_argument(
        "--repeats", type=int, default=10, help="timed runs of the fast paths (default 10)"
    )
    p.add_argument(
        "--peer-repeats",
        type=int,
        default=2,
        help="timed runs of the slow NumPy/pyoptflow peers (default 2)",
    )
    p.add_argument(
        "--bandwidth-mib",
        type=int,
        default=256,
        help="size of the copy that measures memory bandwidth, MiB (default 256)",
    )
    p.set_defaults(func=_main)
