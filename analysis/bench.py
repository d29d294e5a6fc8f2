"""Every speed figure of the package, measured in one run on this machine: ``python -m analysis.bench``.

    python -m analysis.bench --json results/bench.json --markdown BENCHMARKS.md
    python -m analysis.bench --quick --json /tmp/bench.json          # under 2 minutes
    python -m analysis.bench --render results/bench.json --markdown BENCHMARKS.md   # tables only

Measured (each figure the median of ``--repeats`` timed repeats):

* bare physics of the environments' own models: ``mujoco.rollout`` of one model per env (8 envs,
  ``nthread`` threads) along constant-velocity hand paths at the env's settings, as physics steps/s and the
  agent steps/s they allow (80 physics steps per agent step): the physics limit;
* agent steps/s of the single env, of the vector env (8) with a no-op filter (a belief that never
  changes: the environment's own cost) and with the shipped learned filter, per scene preset;
* the shipped filter's step (one pixel move: prediction, likelihood, normalisation) at B = 1, 8, 64, as
  the environments call it (five moves per ``step_moves``), next to the fused floor: the same
  mathematics written directly with every index map precomputed (one gather for the shift, the stay rule
  on the edge, one ``baddbmm`` for the five moves' likelihoods, the add and the normalisation);
* likelihood maps/s of the factorized and the U-Net observation model (B = 8, five moves per call) and
  their per-episode image encoding;
* the whole learned-filter step of ``analysis.filter_eval`` (B = 50): factorized vs U-Net;
* the particle filter's update (B = 8, 1,000 particles each, resampling every update) against a loop
  over the filters calling filterpy's ``systematic_resample`` on the same weights.

Speed is reported in ratios measured in the same run: absolute numbers vary ~3x between machines here.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

PRESETS = ("uncluttered", "cluttered", "mesh")
BATCHES = (1, 8, 64)
NUM_ENVS = 8


def _median_time(fn, seconds: float, repeats: int, min_calls: int = 1) -> float:
    """Median over ``repeats`` of the mean seconds per call, each repeat ``seconds / repeats`` long."""
    return _interleaved({"x": (fn, min_calls)}, seconds, repeats)["x"]


def _interleaved(fns: dict, seconds: float, repeats: int) -> dict:
    """``{name: median seconds per call}`` of ``fns`` ``{name: (fn, min_calls)}``, timed in turns (one
    repeat of each, then the next round), so a change in the machine's load between measurements
    shifts all of them alike and their ratios hold."""
    for fn, _ in fns.values():
        fn()  # warm-up
    per: dict = {k: [] for k in fns}
    budget = seconds / repeats
    for _ in range(repeats):
        for name, (fn, min_calls) in fns.items():
            n, t0 = 0, time.perf_counter()
            while n < min_calls or time.perf_counter() - t0 < budget:
                fn()
                n += 1
            per[name].append((time.perf_counter() - t0) / n)
    return {k: statistics.median(v) for k, v in per.items()}


# -- environments ---------------------------------------------------------------------------------------
def _noop_filter():
    import torch

    from tactile_bayes import Filter

    class NoOpFilter(Filter):
        """A uniform belief that never changes: isolates the environment's own cost."""

        observation_model = None

        def reset(self, image, prior=None):
            self.image = image
            self._lb = torch.full(image.shape, -math.log(image.shape[1] * image.shape[2]))
            return self

        def reset_rows(self, rows, images, prior=None):
            self.image = images

        def predict(self, action):
            return self

        def update(self, observation, action):
            return self

        def step_moves(self, observations, actions):
            return self

        @property
        def log_belief(self):
            return self._lb

    return NoOpFilter()


def physics_call(preset: str, nthread: int):
    """Bare ``mujoco.rollout`` of one agent step of the environments' own models: ``(fn, closer, steps)``."""
    import numpy as np

    from envs import sim
    from envs.tabletop import MOVES_PER_ACTION, TabletopCore

    core = TabletopCore(
        num_envs=NUM_ENVS, task="localization", scene=preset, filter="uniform", nthread=nthread
    )
    core.reset(list(range(NUM_ENVS)), [np.random.default_rng(i) for i in range(NUM_ENVS)])
    models = [r.model for r in core.rows]
    states = np.stack([r.state for r in core.rows])
    k = core.substeps * MOVES_PER_ACTION
    rng = np.random.default_rng(0)
    direction = rng.normal(size=(NUM_ENVS, 2))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    step_len = core.pitch / core.substeps
    path = states[:, None, 1:3] + direction[:, None, :] * step_len * np.arange(1, k + 1)[None, :, None]
    mocap = np.concatenate(
        [
            path + sim.WELD_LEAD * direction[:, None] * step_len / sim.TIMESTEP,
            np.full((NUM_ENVS, k, 1), sim.HAND_HEIGHT),
        ],
        axis=2,
    )
    stepper = sim.Stepper(nthread=nthread)
    sigs = [r.signature for r in core.rows]

    def close():
        stepper.close()
        core.close()

    return (lambda: stepper.run(models, states, mocap, sigs)), close, k


def single_env_call(preset: str):
    import numpy as np

    import envs

    env = envs.TactileLocalizationEnv(scene=preset)
    env.reset(seed=0)
    rng = np.random.default_rng(0)

    def one():
        _, _, term, trunc, _ = env.step(int(rng.integers(4)))
        if term or trunc:
            env.reset()

    return one, env.close


def vector_env_call(preset: str, nthread: int, filt=None):
    import numpy as np

    import envs

    vec = envs.make_vec("TactileLocalization-v0", NUM_ENVS, scene=preset, nthread=nthread, filter=filt)
    vec.reset(seed=0)
    rng = np.random.default_rng(0)
    return (lambda: vec.step(rng.integers(0, 4, NUM_ENVS))), vec.close


def environments(preset: str, nthread: int, seconds: float, repeats: int) -> dict:
    """Physics limit, single env and the vector env with the no-op and the shipped filter, interleaved."""
    phys, close_phys, k = physics_call(preset, nthread)
    single, close_single = single_env_call(preset)
    noop, close_noop = vector_env_call(preset, nthread, _noop_filter())
    shipped, close_shipped = vector_env_call(preset, nthread)
    try:
        t = _interleaved(
            {"physics": (phys, 1), "single": (single, 5), "noop": (noop, 3), "shipped": (shipped, 3)},
            4 * seconds,
            repeats,
        )
    finally:
        for close in (close_phys, close_single, close_noop, close_shipped):
            close()
    return {
        "physics_steps_per_s": NUM_ENVS * k / t["physics"],
        "physics_agent_steps_per_s": NUM_ENVS / t["physics"],
        "single_env_steps_per_s": 1.0 / t["single"],
        "vec_env_noop_steps_per_s": NUM_ENVS / t["noop"],
        "vec_env_steps_per_s": NUM_ENVS / t["shipped"],
    }


# -- the filter step and its floor ------------------------------------------------------------------------
def _moves(filt, obs, act) -> None:
    step_moves = getattr(filt, "step_moves", None)
    if callable(step_moves):
        step_moves(obs, act)
    else:  # a filter without step_moves (the code before the speed work): one step per move
        for m in range(act.shape[1]):
            filt.step(obs[:, m], act[:, m])


def _inputs(b: int, seed: int = 0):
    import torch

    g = torch.Generator().manual_seed(seed)
    return (
        torch.rand(b, 64, 64, generator=g),
        torch.randn(b, 5, 16, 2, generator=g) * 2,
        torch.randint(0, 4, (b, 5), generator=g),
    )


def filter_and_floor_ms(b: int, seconds: float, repeats: int) -> dict:
    """ms per pixel move of the shipped filter (five moves per call, as the environments step it) and of
    :class:`FusedFloor`, timed in turns."""
    import torch

    import tactile_bayes as tb

    filt = tb.load_pretrained("tabletop", on_degenerate="reset")
    image, obs, act = _inputs(b)
    floor = FusedFloor(b)
    with torch.inference_mode():
        filt.reset(image)
        t = _interleaved(
            {"step": (lambda: _moves(filt, obs, act), 1), "floor": (floor.five, 1)}, 2 * seconds, repeats
        )
    return {k: v / 5 * 1e3 for k, v in t.items()}


class FusedFloor:
    """The shipped filter's mathematics for five moves, written directly, every index map precomputed:

    e = MLP(asinh(o / s), one_hot(a));  L = beta (F(I)^T e + b(I))      one baddbmm for the 5 moves
    per move:  p = gather(bel, src[a]); p[entry] = -inf; p[edge] = logaddexp(p[edge], bel[edge])
               x = p + L_m;  bel = x - max x - log sum exp(x - max x)
    """

    def __init__(self, b: int):
        import torch

        import tactile_bayes as tb

        filt = tb.load_pretrained("tabletop")
        self.model = filt.observation_model
        self.beta = filt.likelihood_scale
        image, self.obs, act = _inputs(b)
        with torch.inference_mode():
            self.enc = self.model.encode_image(image)
            kern = filt.transition.log_kernel().flatten(1)
        k = filt.transition.kernel_size
        h = w = 64
        rows = torch.arange(h)[:, None].expand(h, w)
        cols = torch.arange(w)[None, :].expand(h, w)
        src, entry, edge = [], [], []
        for tap in kern.argmax(dim=1).tolist():
            dr, dc = tap // k - k // 2, tap % k - k // 2
            inside = (rows - dr >= 0) & (rows - dr < h) & (cols - dc >= 0) & (cols - dc < w)
            src.append(torch.where(inside, (rows - dr) * w + cols - dc, rows * w + cols).flatten())
            entry.append((~inside).flatten().nonzero().flatten())
            leaves = (rows + dr < 0) | (rows + dr >= h) | (cols + dc < 0) | (cols + dc >= w)
            edge.append(leaves.flatten().nonzero().flatten())
        self.src = [torch.stack(src)[act[:, m]] for m in range(5)]
        self.entry = [torch.stack(entry)[act[:, m]] for m in range(5)]
        self.edge = [torch.stack(edge)[act[:, m]] for m in range(5)]
        self.act = act
        self.bel = torch.full((b, h * w), -math.log(h * w))

    def five(self) -> None:
        import torch

        m = self.model
        x = torch.cat(
            [
                torch.asinh(self.obs * (1.0 / m.obs_scale)).flatten(-2),
                torch.nn.functional.one_hot(self.act, 4),
            ],
            dim=-1,
        )
        e = m.observation_encoder(x)
        ll = torch.baddbmm(self.enc.bias, e, self.enc.features)
        bel = self.bel
        for k in range(5):
            p = bel.gather(1, self.src[k])
            p.scatter_(1, self.entry[k], -math.inf)
            cells = self.edge[k]
            p.scatter_(1, cells, torch.logaddexp(p.gather(1, cells), bel.gather(1, cells)))
            x = p.add(ll[:, k], alpha=self.beta)
            x = x - x.amax(dim=1, keepdim=True)
            bel = x - x.clamp(min=-87.0).exp().sum(dim=1, keepdim=True).log()
        self.bel = bel


def likelihood_models(seconds: float, repeats: int) -> dict:
    import torch

    import tactile_bayes as tb

    out: dict = {"maps_per_s": {}, "encode_ms": {}}
    image, obs, act = _inputs(NUM_ENVS)
    for name, pretrained in (("factorized", "tabletop"), ("unet", "tabletop-unet")):
        if pretrained not in tb.available_pretrained():
            continue
        model = tb.load_pretrained(pretrained).observation_model
        with torch.inference_mode():
            enc = model.encode_image(image)
            dt = _median_time(
                lambda model=model, enc=enc: model.log_likelihood(obs, act, enc), seconds, repeats
            )
            out["maps_per_s"][name] = NUM_ENVS * 5 / dt
            out["encode_ms"][name] = (
                _median_time(lambda model=model: model.encode_image(image), seconds, repeats) * 1e3
            )
    return out


def learned_step_ms(seconds: float, repeats: int, batch: int = 50) -> dict:
    """The whole per-move step of the two learned filters at filter_eval's batch size."""
    import torch

    import tactile_bayes as tb

    out = {}
    image, obs, act = _inputs(batch, seed=1)
    for name, pretrained in (("factorized", "tabletop"), ("unet", "tabletop-unet")):
        if pretrained not in tb.available_pretrained():
            continue
        filt = tb.load_pretrained(pretrained, on_degenerate="reset")
        with torch.inference_mode():
            filt.reset(image)
            out[name] = _median_time(lambda f=filt: _moves(f, obs, act), seconds, repeats) / 5 * 1e3
    return out


def particle_vs_filterpy(seconds: float, repeats: int, b: int = 8, n: int = 1000) -> dict:
    """One step of ``b`` particle filters of ``n`` particles: ``ParticleFilter`` (batched predict with its
    jitter, then update: likelihood at the particles, normalisation, resampling) against a loop over the
    ``b`` filters doing the same in numpy with filterpy's ``systematic_resample``. Each call reads the
    next of 16 random likelihood maps and the jitter keeps the particles apart, so both resample every
    filter at every update (``ess_threshold=1``)."""
    import numpy as np
    import torch
    from filterpy.monte_carlo import systematic_resample

    import tactile_bayes as tb
    from tactile_bayes.observation import GivenLikelihood

    g = torch.Generator().manual_seed(0)
    maps = torch.randn(16, b, 64, 64, generator=g)
    act = torch.zeros(b, dtype=torch.long)
    pf = tb.ParticleFilter(GivenLikelihood(), num_particles=n, ess_threshold=1.0, generator=g)
    calls = {"ours": 0, "theirs": 0}

    def ours():
        pf.predict(act)
        pf.update(maps[calls["ours"] % 16], act)
        calls["ours"] += 1

    rng = np.random.default_rng(0)
    lik = maps.numpy().astype(np.float64)
    with torch.inference_mode():
        pf.reset(torch.zeros(b, 64, 64))
        pos = pf.positions.numpy().astype(np.float64)
        logw = pf.log_weights.numpy().astype(np.float64)
        before = int(pf.num_resamples.sum())

        def theirs():
            m = lik[calls["theirs"] % 16]
            calls["theirs"] += 1
            for i in range(b):
                p = pos[i] + np.array([-1.0, 0.0]) + pf.motion_noise * rng.normal(size=(n, 2))
                stay = ((p + 0.5) < 0).any(axis=1) | ((p + 0.5) >= 64).any(axis=1)
                p[stay] = pos[i][stay]
                cells = np.clip(np.rint(p).astype(np.int64), 0, 63)
                lw = logw[i] + m[i, cells[:, 0], cells[:, 1]]
                w = np.exp(lw - lw.max())
                w /= w.sum()
                pos[i] = p[systematic_resample(w)]
                logw[i] = -math.log(n)

        t = _interleaved({"ours": (ours, 1), "theirs": (theirs, 1)}, 2 * seconds, repeats)
        resampled = (int(pf.num_resamples.sum()) - before) / max(1, calls["ours"] * b)
    return {
        "particle_update_ms": t["ours"] * 1e3,
        "filterpy_loop_ms": t["theirs"] * 1e3,
        "speedup": t["theirs"] / t["ours"],
        "fraction_resampled": resampled,
        "filters": b,
        "particles": n,
    }


# -- the whole run ------------------------------------------------------------------------------------------
def machine() -> dict:
    import mujoco
    import numpy as np
    import torch

    return {
        "cpus": os.cpu_count(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "python": sys.version.split()[0],
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS"),
        "mujoco": mujoco.__version__,
        "numpy": np.__version__,
        "load_average": [round(x, 2) for x in os.getloadavg()] if hasattr(os, "getloadavg") else None,
    }


def run(
    quick: bool = False,
    presets=PRESETS,
    nthread: int | None = None,
    seconds: float | None = None,
    repeats: int | None = None,
    log=print,
) -> dict:
    """Every measurement (see the module docstring) as one JSON-able dict. ``seconds`` per measurement and
    ``repeats`` timed repeats default to 3 s / 5 (``quick``: 0.6 s / 3)."""

    from envs.filters import filter_threads

    seconds = seconds if seconds is not None else (0.6 if quick else 3.0)
    repeats = repeats if repeats is not None else (3 if quick else 5)
    with filter_threads():  # one torch thread, as the environments use; the caller's setting is restored
        return _run(quick, presets, nthread, seconds, repeats, log)


def _run(quick: bool, presets, nthread, seconds: float, repeats: int, log) -> dict:
    nthread = min(NUM_ENVS, os.cpu_count() or 1) if nthread is None else nthread
    t_start = time.perf_counter()
    report: dict = {
        "machine": machine(),
        "settings": {
            "quick": quick,
            "num_envs": NUM_ENVS,
            "nthread": nthread,
            "seconds": seconds,
            "repeats": repeats,
        },
        "physics_steps_per_s": {},
        "physics_agent_steps_per_s": {},
        "single_env_steps_per_s": {},
        "vec_env_noop_steps_per_s": {},
        "vec_env_steps_per_s": {},
        "filter_step_ms": {},
        "filter_floor_ms": {},
    }
    for preset in presets:
        env = environments(preset, nthread, seconds, repeats)
        for key, value in env.items():
            report[key][preset] = value
        log(
            f"{preset:12s} physics limit {env['physics_agent_steps_per_s']:7.0f}  "
            f"single {env['single_env_steps_per_s']:6.0f}  vec no-op {env['vec_env_noop_steps_per_s']:6.0f}  "
            f"vec shipped filter {env['vec_env_steps_per_s']:6.0f} agent steps/s"
        )
    for b in BATCHES if not quick else (1, 8):
        t = filter_and_floor_ms(b, seconds, repeats)
        report["filter_step_ms"][str(b)], report["filter_floor_ms"][str(b)] = t["step"], t["floor"]
        log(f"filter step B={b:3d}: {t['step']:.3f} ms, floor {t['floor']:.3f} ms")
    lik = likelihood_models(seconds, repeats)
    report["likelihood_maps_per_s"] = lik["maps_per_s"]
    report["encode_image_ms"] = lik["encode_ms"]
    report["learned_step_ms"] = learned_step_ms(seconds, repeats, batch=8 if quick else 50)
    report["learned_step_batch"] = 8 if quick else 50
    pf = particle_vs_filterpy(seconds, repeats)
    report["particle"] = pf
    report["particle_vs_filterpy_speedup"] = pf["speedup"]
    report["ratios"] = ratios(report)
    report["seconds"] = round(time.perf_counter() - t_start, 1)
    return report


def ratios(r: dict) -> dict:
    out: dict = {"vec_filter_over_noop": {}, "vec_noop_over_physics": {}, "vec_filter_over_physics": {}}
    for p, lim in r["physics_agent_steps_per_s"].items():
        out["vec_filter_over_noop"][p] = r["vec_env_steps_per_s"][p] / r["vec_env_noop_steps_per_s"][p]
        out["vec_noop_over_physics"][p] = r["vec_env_noop_steps_per_s"][p] / lim
        out["vec_filter_over_physics"][p] = r["vec_env_steps_per_s"][p] / lim
    out["filter_step_over_floor"] = {
        b: r["filter_step_ms"][b] / r["filter_floor_ms"][b] for b in r["filter_step_ms"]
    }
    ls = r.get("learned_step_ms", {})
    if "factorized" in ls and "unet" in ls:
        out["learned_unet_over_factorized"] = ls["unet"] / ls["factorized"]
    return out


# -- BENCHMARKS.md ------------------------------------------------------------------------------------------
def markdown(
    r: dict,
    command: str,
    json_path: str | None,
    baseline: dict | None = None,
    baseline_path: str | None = None,
) -> str:
    m, q = r["machine"], r["ratios"]
    lines = [
        "# Benchmarks",
        "",
        "Generated by `analysis.bench` from "
        + (f"`{json_path}`" if json_path else "one run")
        + f" (render again with `python -m analysis.bench --render {json_path or 'PATH'} --markdown BENCHMARKS.md`).",
        "Every figure is the median of repeated timings, all measured in the same run, so the ratios hold on this",
        "machine; absolute numbers vary about 3x between machines and with load.",
        "",
        f"Machine: {m['cpus']} CPU cores ({m['processor']}), {m['platform']}, python {m['python']}, torch {m['torch']}"
        f" with {m['torch_threads']} intra-op thread(s) (OMP_NUM_THREADS={m['OMP_NUM_THREADS']}), MuJoCo {m['mujoco']},"
        f" numpy {m['numpy']}; load average at the start {m['load_average']}."
        + (" `--quick` run: short timings." if r["settings"]["quick"] else ""),
        "",
        "## Environments",
        "",
        "```bash",
        command,
        "```",
        "",
        f"Agent steps/s (one agent step = 5 pixel moves = 80 physics steps of 4 ms + 5 belief updates); "
        f"{r['settings']['num_envs']} envs, {r['settings']['nthread']} rollout threads. The physics limit is bare "
        "`mujoco.rollout` of the environments' own models.",
        "",
        "| preset | physics steps/s | physics limit | single env | vector env, no-op filter "
        "| vector env, shipped filter | shipped / no-op | no-op / limit | shipped / limit |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for p, lim in r["physics_agent_steps_per_s"].items():
        lines.append(
            f"| {p} | {r['physics_steps_per_s'][p]:,.0f} | {lim:,.0f} | {r['single_env_steps_per_s'][p]:,.0f} | "
            f"{r['vec_env_noop_steps_per_s'][p]:,.0f} | {r['vec_env_steps_per_s'][p]:,.0f} | "
            f"{q['vec_filter_over_noop'][p]:.2f} | {q['vec_noop_over_physics'][p]:.2f} | "
            f"{q['vec_filter_over_physics'][p]:.2f} |"
        )
    lines += [
        "",
        "## The filter step and its floor",
        "",
        "```bash",
        command,
        "```",
        "",
        'ms per pixel move of the shipped learned filter (`load_pretrained("tabletop")`: pruned single-tap '
        "ConvTransition, factorized f_O, likelihood_scale), stepped five moves per `step_moves` call as the "
        "environments do, next to the fused floor (the same mathematics written directly, index maps "
        "precomputed; see `analysis.bench.FusedFloor`).",
        "",
        "| B | filter step (ms) | fused floor (ms) | step / floor |",
        "|---|---|---|---|",
    ]
    for b in r["filter_step_ms"]:
        lines.append(
            f"| {b} | {r['filter_step_ms'][b]:.3f} | {r['filter_floor_ms'][b]:.3f} | "
            f"{q['filter_step_over_floor'][b]:.2f} |"
        )
    lines += [
        "",
        "## Learned observation models",
        "",
        "```bash",
        command,
        "```",
        "",
        f"Likelihood maps/s at B = {NUM_ENVS}, five moves per call (the per-update part), and the per-episode "
        "`encode_image` of the B images (ms); then the whole per-move filter step (prediction, likelihood, "
        f"normalisation) at B = {r['learned_step_batch']}, the batch size of `analysis.filter_eval`.",
        "",
        "| model | maps/s | encode_image (ms) | whole filter step (ms) |",
        "|---|---|---|---|",
    ]
    for name, mps in r["likelihood_maps_per_s"].items():
        step = r["learned_step_ms"].get(name)
        lines.append(
            f"| {name} | {mps:,.0f} | {r['encode_image_ms'][name]:.1f} | {'' if step is None else f'{step:.3f}'} |"
        )
    if "learned_unet_over_factorized" in q:
        lines += ["", f"Whole step, U-Net / factorized: {q['learned_unet_over_factorized']:.1f}x."]
    pf = r["particle"]
    lines += [
        "",
        "## Particle filter vs filterpy",
        "",
        "```bash",
        command,
        "```",
        "",
        f"One step (predict with jitter, update: likelihood at the particles, normalisation, resampling) of "
        f"{pf.get('filters', 8)} filters x {pf.get('particles', 1000):,} particles against a Python loop over "
        "the filters doing the same with numpy and `filterpy.monte_carlo.systematic_resample`; fraction of "
        f"updates that resampled: {pf.get('fraction_resampled', float('nan')):.2f}.",
        "",
        "| ParticleFilter.update (ms) | filterpy loop (ms) | speed-up |",
        "|---|---|---|",
        f"| {pf['particle_update_ms']:.3f} | {pf['filterpy_loop_ms']:.3f} | {pf['speedup']:.1f}x |",
        "",
        f"The whole run took {r['seconds']:.0f} s.",
        "",
    ]
    if baseline is not None:
        lines += _baseline_table(r, baseline, baseline_path)
    return "\n".join(lines)


def _baseline_table(r: dict, base: dict, path: str | None) -> list[str]:
    """Within-run ratios of this run next to those of an earlier run (``--baseline``): only ratios
    compare across runs on a shared machine."""
    qa, qb = r["ratios"], base["ratios"]
    rows = []
    for p in r["physics_agent_steps_per_s"]:
        if p in qb["vec_filter_over_noop"]:
            rows.append(
                (
                    f"{p}: vector env, shipped / no-op filter",
                    qb["vec_filter_over_noop"][p],
                    qa["vec_filter_over_noop"][p],
                )
            )
            rows.append(
                (
                    f"{p}: vector env, no-op filter / physics limit",
                    qb["vec_noop_over_physics"][p],
                    qa["vec_noop_over_physics"][p],
                )
            )
            rows.append(
                (
                    f"{p}: vector env, shipped filter / physics limit",
                    qb["vec_filter_over_physics"][p],
                    qa["vec_filter_over_physics"][p],
                )
            )
    for b in r["filter_step_ms"]:
        if b in qb["filter_step_over_floor"]:
            rows.append(
                (
                    f"filter step / fused floor, B = {b}",
                    qb["filter_step_over_floor"][b],
                    qa["filter_step_over_floor"][b],
                )
            )
    if "learned_unet_over_factorized" in qa and "learned_unet_over_factorized" in qb:
        rows.append(
            (
                "whole filter step, U-Net / factorized",
                qb["learned_unet_over_factorized"],
                qa["learned_unet_over_factorized"],
            )
        )
    rows.append(
        (
            "particle update vs filterpy loop (speed-up)",
            base["particle_vs_filterpy_speedup"],
            r["particle_vs_filterpy_speedup"],
        )
    )
    out = [
        "## Before and after the speed work",
        "",
        f"The same command on the code before the speed work (`{base['command']}`, JSON `{path}`), run just "
        "before; each column's ratios come from its own run.",
        "",
        "| ratio | before | after |",
        "|---|---|---|",
    ]
    out += [f"| {name} | {a:.2f} | {b:.2f} |" for name, a, b in rows]
    return [*out, ""]


def _atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _read_json(parser, path: Path, flag: str) -> dict:
    try:
        report = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        parser.error(f"{flag}: cannot read {path}: {err}")
    if not isinstance(report, dict) or "ratios" not in report or "command" not in report:
        parser.error(f"{flag}: {path} is not a JSON written by analysis.bench")
    return report


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m analysis.bench",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--quick", action="store_true", help="short timings, B = 1 and 8 only (under 2 minutes)")
    p.add_argument("--json", type=Path, default=None, help="write the measurements here")
    p.add_argument("--markdown", type=Path, default=None, help="write BENCHMARKS.md-style tables here")
    p.add_argument("--render", type=Path, default=None, help="only render --markdown from this JSON")
    p.add_argument(
        "--baseline",
        type=Path,
        default=None,
        help="an earlier run's JSON: add a before/after table of ratios",
    )
    p.add_argument("--presets", default=",".join(PRESETS), help="comma-separated scene presets")
    p.add_argument("--nthread", type=int, default=None, help="rollout threads (default: one per core, <= 8)")
    p.add_argument(
        "--seconds", type=float, default=None, help="time per measurement (default 3, --quick 0.6)"
    )
    p.add_argument(
        "--repeats", type=int, default=None, help="timed repeats per figure (default 5, --quick 3)"
    )
    args = p.parse_args(argv)
    presets = [s.strip() for s in args.presets.split(",") if s.strip()]
    bad = [s for s in presets if s not in PRESETS]
    if bad or not presets:
        p.error(f"--presets: unknown {bad}; expected some of {list(PRESETS)}")
    if args.nthread is not None and args.nthread < 0:
        p.error(f"--nthread: expected an integer >= 0, got {args.nthread}")
    if args.seconds is not None and not (args.seconds > 0 and math.isfinite(args.seconds)):
        p.error(f"--seconds: expected a positive number, got {args.seconds}")
    if args.repeats is not None and args.repeats < 1:
        p.error(f"--repeats: expected an integer >= 1, got {args.repeats}")
    baseline = _read_json(p, args.baseline, "--baseline") if args.baseline is not None else None
    baseline_path = str(args.baseline) if args.baseline is not None else None
    if args.render is not None:
        if args.markdown is None:
            p.error("--render needs --markdown")
        report = _read_json(p, args.render, "--render")
        _atomic_write_text(
            args.markdown, markdown(report, report["command"], str(args.render), baseline, baseline_path)
        )
        return 0
    report = run(
        quick=args.quick,
        presets=presets,
        nthread=args.nthread,
        seconds=args.seconds,
        repeats=args.repeats,
        log=lambda s: print(s, flush=True),
    )
    report["command"] = "python -m analysis.bench " + " ".join(argv if argv is not None else sys.argv[1:])
    report = json.loads(json.dumps(report))  # the tables are rendered from exactly what the JSON holds
    print(json.dumps(report["ratios"], indent=1))
    if args.json is not None:
        _atomic_write_text(args.json, json.dumps(report, indent=2))
    if args.markdown is not None:
        where = str(args.json) if args.json else None
        _atomic_write_text(args.markdown, markdown(report, report["command"], where, baseline, baseline_path))
    return 0


if __name__ == "__main__":
    sys.exit(main())
