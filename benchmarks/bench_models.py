"""Per-update cost of the learned observation models alone: ``python benchmarks/bench_models.py``.

``encode_image`` runs once per episode and is timed separately; the per-update part is what a filter
pays at every pixel move (the factorized model's claim: >= 10x cheaper than the U-Net's decoder).
"""

from __future__ import annotations

import dataclasses
import time

import torch

from tactile_bayes.cli import run
from tactile_bayes.models import FactorizedObservationModel, UNetObservationModel


@dataclasses.dataclass
class Args:
    batch: tuple[int, ...] = (1, 8, 50)
    """batch sizes to time"""
    repeats: int = 50
    """timed calls per per-update measurement (after warm-up; encode_image: a fifth of it, at least 1)"""
    threads: int = 1
    """torch intra-op threads"""


def _time(fn, repeats: int = 50) -> float:
    for _ in range(3):
        fn()
    t = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t) / repeats * 1e3


def main(args: Args) -> None:
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    models = {"unet": UNetObservationModel().eval(), "factorized": FactorizedObservationModel().eval()}
    with torch.inference_mode():
        for b in args.batch:
            img, obs, act = torch.rand(b, 64, 64), torch.randn(b, 16, 2), torch.randint(0, 4, (b,))
            row = {}
            for name, m in models.items():
                enc = m.encode_image(img)
                row[name] = (
                    _time(lambda m=m, img=img: m.encode_image(img), max(1, args.repeats // 5)),
                    _time(lambda m=m, enc=enc, obs=obs, act=act: m(obs, act, enc), args.repeats),
                )
            (ue, uu), (fe, fu) = row["unet"], row["factorized"]
            print(
                f"B={b:3d}  unet: encode {ue:7.3f} ms  update {uu:7.3f} ms | factorized: encode {fe:7.3f} ms  "
                f"update {fu:7.3f} ms | update speed-up {uu / fu:5.1f}x",
                flush=True,
            )


if __name__ == "__main__":
    run(main, Args, prog="python benchmarks/bench_models.py", description=__doc__.split("\n\n")[0])
