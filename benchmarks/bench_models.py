"""Per-update cost of the learned observation models alone: ``python benchmarks/bench_models.py``.

``encode_image`` runs once per episode and is timed separately; the per-update part is what a filter
pays at every pixel move (the factorized model's claim: >= 10x cheaper than the U-Net's decoder).
"""

from __future__ import annotations

import time

import torch

from tactile_bayes.models import FactorizedObservationModel, UNetObservationModel


def _time(fn, repeats: int = 50) -> float:
    for _ in range(3):
        fn()
    t = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t) / repeats * 1e3


def main() -> None:
    torch.set_num_threads(1)
    torch.manual_seed(0)
    models = {"unet": UNetObservationModel().eval(), "factorized": FactorizedObservationModel().eval()}
    with torch.inference_mode():
        for b in (1, 8, 50):
            img, obs, act = torch.rand(b, 64, 64), torch.randn(b, 16, 2), torch.randint(0, 4, (b,))
            row = {}
            for name, m in models.items():
                enc = m.encode_image(img)
                row[name] = (
                    _time(lambda m=m, img=img: m.encode_image(img), 10),
                    _time(lambda m=m, enc=enc, obs=obs, act=act: m(obs, act, enc)),
                )
            (ue, uu), (fe, fu) = row["unet"], row["factorized"]
            print(
                f"B={b:3d}  unet: encode {ue:7.3f} ms  update {uu:7.3f} ms | factorized: encode {fe:7.3f} ms  "
                f"update {fu:7.3f} ms | update speed-up {uu / fu:5.1f}x",
                flush=True,
            )


if __name__ == "__main__":
    main()
