"""Per-update cost of every filter, with the floor beside it: ``python benchmarks/bench_filters.py``.

The floor is what any log-space update of a ``B x H x W`` grid must at least do: read the belief and the
likelihood once and take one ``exp`` per cell (here: one fused ``(a + b).exp().sum()`` pass). A filter
update within a small factor of it is bound by the grid, not by Python.
"""

from __future__ import annotations

import dataclasses
import json
import platform
import time

import torch

import tactile_bayes as tb
from tactile_bayes.atomic import atomic_write
from tactile_bayes.observation import GivenLikelihood


@dataclasses.dataclass
class Args:
    batch: tuple[int, ...] = (1, 8, 64)
    """batch sizes to time"""
    size: int = 64
    """grid side"""
    repeats: int = 200
    """timed calls per measurement (after warm-up)"""
    threads: int = 1
    """torch intra-op threads (1 is fastest for these small tensors on a 2-core machine)"""
    particles: int = 1000
    """particles per filter for the particle filter"""
    json: str | None = None
    """also write the table as JSON here"""


def _time(fn, repeats: int) -> float:
    for _ in range(5):
        fn()
    t = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t) / repeats * 1e3


def main(args: Args) -> list[dict]:
    torch.set_num_threads(args.threads)
    rows = []
    for b in args.batch:
        image = torch.rand(b, args.size, args.size)
        ll = torch.randn(b, args.size, args.size)
        act = torch.randint(0, 4, (b,))
        lb = torch.log_softmax(torch.randn(b, args.size * args.size), 1).reshape_as(ll)
        filters = {
            "histogram/shift": tb.HistogramFilter(tb.ShiftTransition(0.05), GivenLikelihood()),
            "histogram/conv3": tb.HistogramFilter(tb.ConvTransition(), GivenLikelihood()),
            "particle": tb.ParticleFilter(
                GivenLikelihood(), num_particles=args.particles, generator=torch.Generator().manual_seed(0)
            ),
            "kalman": tb.KalmanFilter(GivenLikelihood()),
            "ukf": tb.UnscentedKalmanFilter(GivenLikelihood()),
        }
        with torch.inference_mode():
            floor = _time(lambda lb=lb, ll=ll: (lb + ll).exp().sum(), args.repeats)
            for name, f in filters.items():
                f.reset(image)
                reps = (
                    args.repeats
                    if b <= 8 or not name.endswith(("kalman", "ukf"))
                    else max(10, args.repeats // 10)
                )
                pred = _time(lambda f=f, act=act: f.predict(act), reps)
                upd = _time(lambda f=f, ll=ll, act=act: f.update(ll, act), reps)
                rows.append(
                    {
                        "filter": name,
                        "batch": b,
                        "predict_ms": round(pred, 4),
                        "update_ms": round(upd, 4),
                        "floor_ms": round(floor, 4),
                        "step_vs_floor": round((pred + upd) / floor, 1),
                    }
                )
                print(
                    f"{name:16s} B={b:3d}  predict {pred:7.3f} ms  update {upd:7.3f} ms   "
                    f"floor {floor:6.3f} ms  (step = {(pred + upd) / floor:5.1f} x floor)",
                    flush=True,
                )
    meta = {
        "machine": platform.processor() or platform.machine(),
        "torch": torch.__version__,
        "threads": args.threads,
        "grid": args.size,
    }
    print(json.dumps(meta))
    if args.json:
        atomic_write(args.json, json.dumps({"meta": meta, "rows": rows}, indent=2).encode())
    return rows


if __name__ == "__main__":
    from tactile_bayes import cli

    cli.run(main, Args, prog="python benchmarks/bench_filters.py")
