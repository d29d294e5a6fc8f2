"""Every speed figure of the package, measured in one run on this machine: ``python -m analysis.bench``.

    python -m analysis.bench --json results/bench/bench.json --markdown BENCHMARKS.md
    python -m analysis.bench --quick --json /tmp/bench.json          # under 5 minutes, PPO training included
    python -m analysis.bench --render results/bench/bench.json --markdown BENCHMARKS.md   # tables only
    python -m analysis.bench --particle-only --json /tmp/particle.json   # the particle filter only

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
* the particle filter's step (B = 8 filters of 1,000 and of 4,096 particles, and B = 64 of 1,000,
  resampling every update) against a loop over the filters doing the same in numpy with filterpy's
  ``systematic_resample`` (``--particle-only`` measures only this).

With ``--every-filter`` also each filter's predict and update (histogram with shift and convolution
transitions, particle, Kalman, UKF) next to the floor, and with ``--fidelity`` the physics' fidelity: the
finger angles along sweeps across primitives against a 10x slower simulation at a 1 ms step.

Speed is reported in ratios measured in the same run: absolute numbers vary ~3x between machines here.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

from analysis.bench_report import NUM_ENVS, markdown, particle_markdown  # noqa: F401
from tactile_bayes import cli
from tactile_bayes.atomic import atomic_write
from tactile_bayes.cli import UserError, command_line, require

PRESETS = ("uncluttered", "cluttered", "mesh")
TRAINING_SCENE = "uncluttered"  # the scene analysis.bench_ppo trains on
BATCHES = (1, 8, 64)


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
    from envs.core.pipeline import MOVES_PER_ACTION
    from envs.tasks.tabletop import TabletopCore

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


def shipped_breakdown(preset: str, nthread: int, seconds: float, repeats: int) -> dict:
    """Where the shipped filter's time goes in the vector env: the no-op-filter env's and the
    shipped-filter env's ms per vector step, timed in turns (:func:`_interleaved`, at least 20 steps per
    repeat, so that episodes restart in each) in a pass of their own, and per shipped vector step the ms
    in the image encoding of restarted episodes (``encode_image``, inside ``reset_rows``) and in the five
    moves' update (``step_moves``), timed by wrapping the filter's two methods, with the episodes
    restarted and the images encoded."""
    import numpy as np

    import envs

    noop = envs.make_vec(
        "TactileLocalization-v0", NUM_ENVS, scene=preset, nthread=nthread, filter=_noop_filter()
    )
    vec = envs.make_vec("TactileLocalization-v0", NUM_ENVS, scene=preset, nthread=nthread)
    try:
        filt = vec.filter
        model = filt.observation_model
        spent = {"encode": 0.0, "moves": 0.0, "images": 0, "steps": 0, "ended": 0}

        def timed(fn, key):
            def wrapper(*a, **k):
                t0 = time.perf_counter()
                try:
                    return fn(*a, **k)
                finally:
                    spent[key] += time.perf_counter() - t0
                    if key == "encode":
                        spent["images"] += int(a[0].shape[0])

            return wrapper

        rng = np.random.default_rng(0)
        for env in (noop, vec):
            env.reset(seed=0)
            for _ in range(10):  # warm-up, untimed
                env.step(rng.integers(0, 4, NUM_ENVS))
        model.encode_image = timed(model.encode_image, "encode")
        filt.step_moves = timed(filt.step_moves, "moves")

        def shipped():
            _, _, term, trunc, _ = vec.step(rng.integers(0, 4, NUM_ENVS))
            spent["steps"] += 1
            spent["ended"] += int((term | trunc).sum())

        t = _interleaved(
            {"noop": (lambda: noop.step(rng.integers(0, 4, NUM_ENVS)), 20), "shipped": (shipped, 20)},
            seconds,
            repeats,
        )
    finally:
        vec.close()
        noop.close()
    steps = spent["steps"]
    return {
        "noop_step_ms": t["noop"] * 1e3,
        "vector_step_ms": t["shipped"] * 1e3,
        "encode_ms_per_step": spent["encode"] / steps * 1e3,
        "moves_ms_per_step": spent["moves"] / steps * 1e3,
        "episodes_per_step": spent["ended"] / steps,
        "images_encoded_per_step": spent["images"] / steps,
    }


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
    breakdown = shipped_breakdown(preset, nthread, 2 * seconds, repeats)
    return {
        "shipped_breakdown": breakdown,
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


# (filters, particles per filter): the B = 8 at the benchmark's 1,000 particles and at one particle per
# cell of the 64 x 64 map, then B = 64, where batching the filters
# into one set of tensor ops (the point of ParticleFilter's design) meets 64 turns of the filterpy loop
PARTICLE_CASES = ((8, 1000), (8, 4096), (64, 1000))


def particle_vs_filterpy(seconds: float, repeats: int, cases=PARTICLE_CASES) -> dict:
    """One step of ``b`` particle filters of ``n`` particles each, for every ``(b, n)`` in ``cases``, all
    timed in turns in one run: ``ParticleFilter`` (predict: the move with the stay-on-edge rule and the
    jitter; update: the bilinear likelihood at the particles, normalisation, ESS, systematic resampling)
    against a plain loop over the ``b`` filters doing the same in numpy with filterpy's
    ``systematic_resample`` (filterpy's resampling functions take one filter's weights at a time).

    Both read the same 16 random likelihood maps and 16 random action vectors in turn (a random walk: an
    always-north walk would park every particle on the top edge), and both resample every filter at every
    update (``ess_threshold=1``: the jitter and the maps keep the weights uneven). The filterpy side reads
    the likelihood of the nearest cell, which is less work than ours (four cells, interpolated in log
    space), skips the ESS, and normalises in float64 numpy.

    Returns ``rows`` (one dict per case) and, for the cases with ``b = 8``, ``by_particles`` keyed by
    ``n`` and the first case's figures as flat keys (the layout of earlier runs)."""
    import numpy as np
    import torch
    from filterpy.monte_carlo import systematic_resample

    import tactile_bayes as tb
    from tactile_bayes.actions import MOVE_DELTAS
    from tactile_bayes.observation import GivenLikelihood

    g = torch.Generator().manual_seed(0)
    deltas = np.asarray(MOVE_DELTAS, dtype=np.float64)
    fns: dict = {}
    filters: dict = {}
    states: dict = {}
    with torch.inference_mode():
        for b, n in cases:
            maps = torch.randn(16, b, 64, 64, generator=g)
            acts = torch.randint(0, 4, (16, b), generator=g)
            lik = maps.numpy().astype(np.float64)
            act_np = acts.numpy()
            pf = tb.ParticleFilter(GivenLikelihood(), num_particles=n, ess_threshold=1.0, generator=g)
            pf.reset(torch.zeros(b, 64, 64))
            filters[b, n] = pf
            state = states[b, n] = {
                "calls": 0,
                "calls_theirs": 0,
                "pos": pf.positions.numpy().astype(np.float64),  # the same start for both
                "logw": pf.log_weights.numpy().astype(np.float64),
                "rng": np.random.default_rng(0),
                "before": int(pf.num_resamples.sum()),
            }

            def ours(pf=pf, state=state, maps=maps, acts=acts):
                k = state["calls"] % 16
                pf.predict(acts[k])
                pf.update(maps[k], acts[k])
                state["calls"] += 1

            def theirs(state=state, b=b, n=n, lik=lik, act_np=act_np, sigma=pf.motion_noise):
                k = state["calls_theirs"] % 16
                state["calls_theirs"] += 1
                m, a = lik[k], act_np[k]
                pos, logw, rng = state["pos"], state["logw"], state["rng"]
                hi = 64 - 0.5 - 1e-3
                for i in range(b):
                    moved = pos[i] + deltas[a[i]]
                    cell = np.floor(moved + 0.5)
                    stay = ((cell < 0) | (cell >= 64)).any(axis=1)
                    moved[stay] = pos[i][stay]
                    p = np.clip(moved + sigma * rng.normal(size=(n, 2)), -0.5, hi)
                    cells = np.floor(p + 0.5).astype(np.int64)
                    lw = logw[i] + m[i, cells[:, 0], cells[:, 1]]
                    w = np.exp(lw - lw.max())
                    w /= w.sum()
                    pos[i] = p[systematic_resample(w)]
                    logw[i] = -math.log(n)

            fns[f"ours_{b}_{n}"] = (ours, 1)
            fns[f"theirs_{b}_{n}"] = (theirs, 1)
        t = _interleaved(fns, 2 * seconds, repeats)
    rows = []
    for b, n in cases:
        st = states[b, n]
        resampled = (int(filters[b, n].num_resamples.sum()) - st["before"]) / (max(1, st["calls"]) * b)
        rows.append(
            {
                "filters": b,
                "particles": n,
                "particle_update_ms": t[f"ours_{b}_{n}"] * 1e3,
                "filterpy_loop_ms": t[f"theirs_{b}_{n}"] * 1e3,
                "speedup": t[f"theirs_{b}_{n}"] / t[f"ours_{b}_{n}"],
                "fraction_resampled": resampled,
            }
        )
    keep = ("particle_update_ms", "filterpy_loop_ms", "speedup", "fraction_resampled")
    out: dict = {
        "filters": cases[0][0],
        "rows": rows,
        "by_particles": {str(r["particles"]): {k: r[k] for k in keep} for r in rows if r["filters"] == 8},
    }
    # the benchmark's case (B = 8, 1,000 particles) keeps the flat keys of earlier runs
    out.update({k: rows[0][k] for k in keep}, particles=cases[0][1])
    return out


# -- the whole run ------------------------------------------------------------------------------------------
def fidelity() -> dict:
    """Physical fidelity, not speed: finger angles along sweeps across primitives at the env's settings
    against 10x slower at a 1 ms step (``--fidelity``)."""
    import mujoco
    import numpy as np

    import envs
    from envs import sim

    objs = [
        envs.Primitive("box", (0.05, 0.05, 0.03), (0.0, 0.0)),
        envs.Primitive("cylinder", (0.045, 0.04), (0.15, 0.15)),
        envs.Primitive("sphere", (0.04,), (-0.15, 0.15)),
        envs.Primitive("capsule", (0.025, 0.04), (0.15, -0.15), 0.5),
    ]
    paths = [
        ((-0.15, 0.0), (0.15, 0.0)),
        ((0.0, -0.15), (0.0, 0.15)),
        ((0.0, 0.15), (0.3, 0.15)),
        ((-0.15, 0.0), (-0.15, 0.3)),
        ((0.15, -0.3), (0.15, 0.0)),
        ((-0.15, -0.01), (0.15, 0.02)),
    ]

    def sweep(dt: float, slow: int):
        saved = (sim.TIMESTEP, sim.WELD_TIMECONST, sim.WELD_LEAD)
        sim.TIMESTEP, sim.WELD_TIMECONST = dt, 2 * dt
        sim.WELD_LEAD = 2 * sim.WELD_TIMECONST - dt
        try:
            cam = sim.Camera(64)
            m = sim.compile_spec(sim.scene_spec(envs.Scene(objs), cam))
            d, lay = mujoco.MjData(m), sim.layout(m)
            speed = cam.pitch() / (sim.SUBSTEPS_PER_MOVE * saved[0]) / slow  # env speed / slow
            out = []
            for p0, p1 in paths:
                p0 = np.array([*p0, sim.HAND_HEIGHT])
                p1 = np.array([*p1, sim.HAND_HEIGHT])
                n = int(round(np.linalg.norm(p1 - p0) / (speed * dt)))
                sim.set_hand(m, d, lay, p0)
                frac = (np.arange(1, n + 1) / n)[:, None]
                v = (p1 - p0) / (n * dt)
                states = sim.Stepper(0).run(
                    [m], sim.get_state(m, d, lay)[None], (p0 + (p1 - p0) * frac + sim.WELD_LEAD * v)[None]
                )[0]
                q = states[:, [lay.state_qpos(i) for i in lay.finger_qpos]]
                out.append((np.linalg.norm(p1 - p0) * frac[:, 0], q))
            return out
        finally:
            sim.TIMESTEP, sim.WELD_TIMECONST, sim.WELD_LEAD = saved

    fast, ref = sweep(sim.TIMESTEP, 1), sweep(0.001, 10)
    devs, peaks = [], []
    for (sf, qf), (sr, qr) in zip(fast, ref, strict=True):
        qi = np.stack([np.interp(sr, sf, qf[:, j]) for j in range(2)], axis=1)
        devs.append(np.abs(qi - qr).mean())
        peaks.append(np.abs(qr).max())
    return {
        "mean_abs_angle_error_rad": float(np.mean(devs)),
        "worst_path_rad": float(np.max(devs)),
        "mean_peak_deflection_rad": float(np.mean(peaks)),
    }


def every_filter_ms(batches=BATCHES, size: int = 64, repeats: int = 200, particles: int = 1000) -> list[dict]:
    """Each filter's ``predict`` and ``update`` (ms, mean of ``repeats`` calls after 5 warm-up calls) on random
    likelihoods at each batch size, next to the floor of any log-space update, one fused
    ``(a + b).exp().sum()`` pass (``--every-filter``)."""
    import torch

    import tactile_bayes as tb
    from tactile_bayes.observation import GivenLikelihood

    def _time(fn, repeats: int) -> float:
        for _ in range(5):
            fn()
        t = time.perf_counter()
        for _ in range(repeats):
            fn()
        return (time.perf_counter() - t) / repeats * 1e3

    rows = []
    for b in batches:
        image = torch.rand(b, size, size)
        ll = torch.randn(b, size, size)
        act = torch.randint(0, 4, (b,))
        lb = torch.log_softmax(torch.randn(b, size * size), 1).reshape_as(ll)
        filters = {
            "histogram/shift": tb.HistogramFilter(tb.ShiftTransition(0.05), GivenLikelihood()),
            "histogram/conv3": tb.HistogramFilter(tb.ConvTransition(), GivenLikelihood()),
            "particle": tb.ParticleFilter(
                GivenLikelihood(), num_particles=particles, generator=torch.Generator().manual_seed(0)
            ),
            "kalman": tb.KalmanFilter(GivenLikelihood()),
            "ukf": tb.UnscentedKalmanFilter(GivenLikelihood()),
        }
        with torch.inference_mode():
            floor = _time(lambda lb=lb, ll=ll: (lb + ll).exp().sum(), repeats)
            for name, f in filters.items():
                f.reset(image)
                reps = repeats if b <= 8 or not name.endswith(("kalman", "ukf")) else max(10, repeats // 10)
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
    return rows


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

    from envs.core.filters import filter_threads

    seconds = seconds if seconds is not None else (0.6 if quick else 3.0)
    repeats = repeats if repeats is not None else (3 if quick else 5)
    with filter_threads():  # one torch thread, as the environments use; the caller's setting is restored
        return _run(quick, presets, nthread, seconds, repeats, log)


def run_particle(quick: bool = False, seconds: float | None = None, repeats: int | None = None) -> dict:
    """Only :func:`particle_vs_filterpy`, with :func:`run`'s defaults and thread setting, as a JSON-able dict
    (``--particle-only``: the section the particle filter's own work changes, in seconds instead of minutes)."""
    from envs.core.filters import filter_threads

    seconds = seconds if seconds is not None else (0.6 if quick else 3.0)
    repeats = repeats if repeats is not None else (3 if quick else 5)
    t_start = time.perf_counter()
    with filter_threads():
        report = {
            "machine": machine(),
            "settings": {"quick": quick, "seconds": seconds, "repeats": repeats, "particle_only": True},
            "particle": particle_vs_filterpy(seconds, repeats),
        }
    report["particle_vs_filterpy_speedup"] = report["particle"]["speedup"]
    report["seconds"] = round(time.perf_counter() - t_start, 1)
    return report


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
        "shipped_breakdown": {},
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
    floor = r["filter_floor_ms"].get(str(NUM_ENVS))
    if r.get("shipped_breakdown") and floor is not None:
        # the most shipped / no-op can reach with this image encoder: the no-op step plus the encodings
        # measured per step plus five moves at the fused floor
        out["vec_filter_over_noop_ceiling"] = {
            p: bd["noop_step_ms"] / (bd["noop_step_ms"] + bd["encode_ms_per_step"] + 5 * floor)
            for p, bd in r["shipped_breakdown"].items()
        }
    ls = r.get("learned_step_ms", {})
    if "factorized" in ls and "unet" in ls:
        out["learned_unet_over_factorized"] = ls["unet"] / ls["factorized"]
    return out


def headline(r: dict) -> dict:
    """The training-speed figures, all from this one run: PPO-Belief's and SB3 PPO's training steps/s
    (``ppo_training``, localisation on the ``TRAINING_SCENE``), their ratio, the physics limit of that
    scene's vector env and PPO-Belief's fraction of it, and per scene the vector env's shipped / no-op
    filter and no-op / physics limit. The PPO figures are None where SB3 is missing or not measured."""
    limit = r["physics_agent_steps_per_s"].get(TRAINING_SCENE)
    out = {
        "physics_limit_steps_per_s": limit,
        "shipped_over_noop": dict(r["ratios"]["vec_filter_over_noop"]),
        "noop_over_limit": dict(r["ratios"]["vec_noop_over_physics"]),
        "ppo_steps_per_s": None,
        "sb3_steps_per_s": None,
        "ppo_vs_sb3": None,
        "ppo_over_limit": None,
    }
    section = r.get("ppo_training")
    if isinstance(section, dict) and "ppo_belief_sps" in section:
        ppo, sb3 = section["ppo_belief_sps"], section["sb3_ppo_sps"]
        out.update(ppo_steps_per_s=ppo, sb3_steps_per_s=sb3, ppo_vs_sb3=round(ppo / sb3, 4))
        if limit:
            out["ppo_over_limit"] = round(ppo / limit, 4)
        one = section.get("one_shard")
        if one:  # the update before agents/shards.py, each measured against SB3 in turns
            out["ppo_one_shard_steps_per_s"] = one["ppo_belief_sps"]
            out["ppo_one_shard_vs_sb3"] = one["ppo_vs_sb3_speedup"]
    return out


def _atomic_write_text(path: Path, text: str) -> None:
    atomic_write(path, text.encode())


def _read_json(path: Path, flag: str) -> dict:
    try:
        report = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise UserError(f"{flag}: cannot read {path}: {err}") from err
    if not isinstance(report, dict) or "ratios" not in report or "command" not in report:
        raise UserError(f"{flag}: {path} is not a JSON written by analysis.bench")
    return report


@dataclasses.dataclass
class Args:
    """Every speed figure of the package, measured in one run on this machine (see the module docstring)."""

    quick: bool = False
    """short timings, B = 1 and 8 only, and 2 timed PPO iterations against SB3 (under 5 minutes)"""
    json: Path | None = None
    """write the measurements here"""
    markdown: Path | None = None
    """write BENCHMARKS.md-style tables here"""
    render: Path | None = None
    """only render --markdown from this JSON (nothing is measured)"""
    baseline: Path | None = None
    """an earlier run's JSON: add a before/after table of ratios"""
    presets: str = ",".join(PRESETS)
    """comma-separated scene presets"""
    nthread: int | None = None
    """rollout threads (None: one per core, at most 8)"""
    seconds: float | None = None
    """time per measurement (None: 3, with --quick 0.6)"""
    repeats: int | None = None
    """timed repeats per figure (None: 5, with --quick 3)"""
    sb3: bool = False
    """also PPO-Belief training against Stable-Baselines3 PPO, 18 iterations (analysis.bench_ppo; pip install
    -e ".[sb3]"; --quick measures it with 2)"""
    training: bool = True
    """with --quick: also the PPO training figures (--no-training skips them; they need the sb3 extra)"""
    particle_only: bool = False
    """measure only the particle filter against filterpy (JSON only: no tables, no baseline)"""
    fidelity: bool = False
    """also the physical fidelity: finger angles against a 10x slower 1 ms reference (~1 minute; JSON only)"""
    every_filter: bool = False
    """also every filter's predict and update against the floor (histogram, particle, Kalman, UKF; JSON only)"""


def check_args(args: Args) -> list[str]:
    """The presets named by ``--presets``, after checking every argument (raises :class:`ArgumentError`)."""
    presets = [s.strip() for s in args.presets.split(",") if s.strip()]
    bad = [s for s in presets if s not in PRESETS]
    require(not bad and bool(presets), f"--presets: unknown {bad}; expected some of {list(PRESETS)}")
    require(
        args.nthread is None or args.nthread >= 0, f"--nthread: expected an integer >= 0, got {args.nthread}"
    )
    require(
        args.seconds is None or (args.seconds > 0 and math.isfinite(args.seconds)),
        f"--seconds: expected a positive number, got {args.seconds}",
    )
    require(
        args.repeats is None or args.repeats >= 1, f"--repeats: expected an integer >= 1, got {args.repeats}"
    )
    require(args.render is None or args.markdown is not None, "--render needs --markdown")
    require(
        not args.particle_only or (args.markdown is None and args.render is None and args.baseline is None),
        "--particle-only writes only --json: the tables need a whole run",
    )
    require(
        not (args.particle_only and (args.sb3 or args.fidelity or args.every_filter)),
        "--particle-only measures nothing else: drop --sb3, --fidelity and --every-filter",
    )
    return presets


def bench(args: Args) -> int:
    presets = check_args(args)
    baseline = _read_json(args.baseline, "--baseline") if args.baseline is not None else None
    baseline_path = str(args.baseline) if args.baseline is not None else None
    if args.render is not None:
        report = _read_json(args.render, "--render")
        _atomic_write_text(
            args.markdown, markdown(report, report["command"], str(args.render), baseline, baseline_path)
        )
        return 0
    if args.particle_only:
        report = run_particle(quick=args.quick, seconds=args.seconds, repeats=args.repeats)
        report["command"] = command_line()
        for row in report["particle"]["rows"]:
            print(
                f"B={row['filters']:3d} N={row['particles']:5d}: ParticleFilter {row['particle_update_ms']:.3f} ms, "
                f"filterpy loop {row['filterpy_loop_ms']:.3f} ms, speed-up {row['speedup']:.1f}x",
                flush=True,
            )
        if args.json is not None:
            _atomic_write_text(args.json, json.dumps(report, indent=2))
        return 0
    report = run(
        quick=args.quick,
        presets=presets,
        nthread=args.nthread,
        seconds=args.seconds,
        repeats=args.repeats,
        log=lambda s: print(s, flush=True),
    )
    if args.fidelity:
        report["fidelity"] = fidelity()
        print("fidelity:", json.dumps(report["fidelity"]), flush=True)
    if args.every_filter:
        report["every_filter"] = every_filter_ms(BATCHES[:2] if args.quick else BATCHES)
    if args.sb3 or (args.quick and args.training):
        from analysis.bench_ppo import bench_section

        report["ppo_training"] = bench_section(quick=args.quick, log=lambda s: print(s, flush=True))
    report.update(headline(report))
    report["command"] = command_line()
    report = json.loads(json.dumps(report))  # the tables are rendered from exactly what the JSON holds
    print(json.dumps(report["ratios"], indent=1))
    if args.json is not None:
        _atomic_write_text(args.json, json.dumps(report, indent=2))
    if args.markdown is not None:
        where = str(args.json) if args.json else None
        _atomic_write_text(args.markdown, markdown(report, report["command"], where, baseline, baseline_path))
    return 0


def main(argv=None) -> int:
    """``python -m analysis.bench ARGS``; ``argv`` defaults to ``sys.argv[1:]``."""
    return cli.run(bench, Args, prog="python -m analysis.bench", argv=argv)


if __name__ == "__main__":
    sys.exit(main())
