"""Speed (and, with --fidelity, physical fidelity) of the tabletop environments.

    python benchmarks/bench_envs.py                 # all presets, 8 envs, ~1 minute on 2 cores
    python benchmarks/bench_envs.py --presets uncluttered --seconds 3 --json out.json
    python benchmarks/bench_envs.py --fidelity      # finger angles vs a 10x slower, 1 ms reference

Reports, per scene preset:

* bare physics: ``mujoco.rollout`` of the environment's own models (one per env, ``nthread`` threads)
  at its settings (4 ms steps, 16 steps per pixel move, 80 per agent step) with the hand driven along
  random constant-velocity paths, as physics steps/s and the agent steps/s it allows (/ 80): the limit
  of this simulator;
* the filter alone: ``filter.step`` on a batch of ``num_envs`` (5 per agent step), default filter;
* the single environment and the vector environment (``num_envs``), in agent steps/s (each agent step
  = 5 pixel moves, 80 physics steps and 5 batched filter updates), random actions, autoreset included;
  and the vector env's throughput as a fraction of bare physics;
* the vector environment with a no-op filter (a belief that never changes): the environment's own
  cost without the filter's, to show where the time goes.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
import sys
import time
from collections.abc import Sequence

import mujoco
import numpy as np
import torch

import envs
from envs import sim
from envs.core.env import make_core
from envs.core.filters import filter_threads
from envs.core.pipeline import MOVES_PER_ACTION
from tactile_bayes import Filter
from tactile_bayes.atomic import atomic_write
from tactile_bayes.cli import require, run


class NoOpFilter(Filter):
    """A filter that does nothing (uniform belief forever): isolates the environment's own cost."""

    observation_model = None

    def reset(self, image, prior=None):
        self.image = image
        self._log_belief = torch.full(image.shape, -math.log(image.shape[1] * image.shape[2]))
        return self

    def reset_rows(self, rows, images):
        self.image = images

    def predict(self, action):
        return self

    def update(self, observation, action):
        return self

    @property
    def log_belief(self):
        return self._log_belief


def _timed(fn, seconds: float, min_iters: int = 3) -> tuple[int, float]:
    fn()  # warm-up
    n, t0 = 0, time.perf_counter()
    while n < min_iters or time.perf_counter() - t0 < seconds:
        fn()
        n += 1
    return n, time.perf_counter() - t0


def bare_physics(preset: str, num_envs: int, nthread: int, seconds: float) -> dict:
    # the environment's own batched core, its episodes set up (the filter plays no part here)
    core = make_core("localization", num_envs=num_envs, nthread=nthread, scene=preset, filter="uniform")
    for i in range(num_envs):
        core.setup_episode(i, np.random.default_rng(i))
    models = [r.model for r in core.rows]
    states = np.stack([r.state for r in core.rows])
    k = core.substeps * MOVES_PER_ACTION
    rng = np.random.default_rng(0)
    start = states[:, 1:3].copy()
    direction = rng.normal(size=(num_envs, 2))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    step_len = core.pitch / core.substeps
    path = start[:, None, :] + direction[:, None, :] * step_len * np.arange(1, k + 1)[None, :, None]
    mocap = np.concatenate(
        [
            path + sim.WELD_LEAD * direction[:, None] * step_len / sim.TIMESTEP,
            np.full((num_envs, k, 1), sim.HAND_HEIGHT),
        ],
        axis=2,
    )
    stepper = sim.Stepper(nthread=nthread)
    n, el = _timed(lambda: stepper.run(models, states, mocap), seconds)
    stepper.close()
    core.close()
    steps = n * num_envs * k / el
    return {"physics_steps_per_s": steps, "agent_steps_per_s_limit": steps / k, "nthread": nthread}


def filter_only(num_envs: int, seconds: float) -> dict:
    f = envs.make_filter(
        envs.default_filter_name(),
        batch_size=num_envs,
        transition_noise=0.0,
        env_info=envs.TactileLocalizationEnv().filter_env_info(),
    )
    with filter_threads():
        f.reset(torch.rand(num_envs, 64, 64))
    obs = torch.zeros(num_envs, 16, 2)
    act = torch.zeros(num_envs, dtype=torch.long)

    def five():
        with filter_threads():
            for _ in range(MOVES_PER_ACTION):
                f.step(obs, act)

    n, el = _timed(five, seconds)
    return {
        "filter": envs.default_filter_name(),
        "agent_steps_per_s": n * num_envs / el,
        "ms_per_batch_update": el / n / 5 * 1e3,
    }


def single_env(preset: str, seconds: float) -> dict:
    env = envs.TactileLocalizationEnv(scene=preset)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    state = {"resets": 0}

    def one():
        _, _, term, trunc, _ = env.step(int(rng.integers(4)))
        if term or trunc:
            env.reset()
            state["resets"] += 1

    n, el = _timed(one, seconds, min_iters=20)
    env.close()
    return {"agent_steps_per_s": n / el, "episodes": state["resets"]}


def vector_env(preset: str, num_envs: int, nthread: int, seconds: float, filt=None) -> dict:
    vec = envs.make_vec("TactileLocalization-v0", num_envs, scene=preset, nthread=nthread, filter=filt)
    vec.reset(seed=0)
    rng = np.random.default_rng(0)
    n, el = _timed(lambda: vec.step(rng.integers(0, 4, num_envs)), seconds, min_iters=10)
    vec.close()
    return {"agent_steps_per_s": n * num_envs / el}


def fidelity() -> dict:
    """Finger angles along sweeps across primitives at the env's settings vs 10x slower at a 1 ms step."""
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


@dataclasses.dataclass
class Args:
    presets: str = "uncluttered,cluttered,mesh"
    """scene presets to measure, comma-separated"""
    num_envs: int = 8
    """sub-environments of the vector env (and the batch of the filter-only measurement)"""
    nthread: int = min(8, os.cpu_count() or 1)
    """mujoco.rollout threads"""
    seconds: float = 4.0
    """time per measurement"""
    fidelity: bool = False
    """also measure physical fidelity (~1 minute)"""
    json: str | None = None
    """also write the report as JSON here"""


def bench(args: Args) -> dict:
    """Measure everything ``args`` asks for, print the table, write ``args.json``; returns the report."""
    require(args.num_envs >= 1, f"--num-envs: expected an integer >= 1, got {args.num_envs}")
    require(args.seconds > 0, f"--seconds: expected a time > 0, got {args.seconds}")
    unknown = sorted(set(args.presets.split(",")) - set(envs.PRESETS))
    require(not unknown, f"--presets: unknown preset(s) {unknown}; expected some of {list(envs.PRESETS)}")
    report = {
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "python": sys.version.split()[0],
            "mujoco": mujoco.__version__,
            "torch": torch.__version__,
            "torch_threads": torch.get_num_threads(),
        },
        "settings": {
            "timestep": sim.TIMESTEP,
            "substeps_per_move": sim.SUBSTEPS_PER_MOVE,
            "moves_per_action": MOVES_PER_ACTION,
            "num_envs": args.num_envs,
            "nthread": args.nthread,
        },
        "filter_only": filter_only(args.num_envs, args.seconds),
        "presets": {},
    }
    print(
        f"filter alone ({report['filter_only']['filter']}, B={args.num_envs}): "
        f"{report['filter_only']['ms_per_batch_update']:.2f} ms per batched update = "
        f"{report['filter_only']['agent_steps_per_s']:.0f} agent steps/s",
        flush=True,
    )
    print(
        f"{'preset':12s} {'physics steps/s':>16s} {'limit agent/s':>14s} {'single agent/s':>15s} "
        f"{'vector agent/s':>15s} {'vector/physics':>15s} {'no-op filter':>13s} {'/physics':>9s}",
        flush=True,
    )
    for preset in args.presets.split(","):
        phys = bare_physics(preset, args.num_envs, args.nthread, args.seconds)
        single = single_env(preset, args.seconds)
        vec = vector_env(preset, args.num_envs, args.nthread, args.seconds)
        noop = vector_env(preset, args.num_envs, args.nthread, args.seconds, filt=NoOpFilter())
        frac = vec["agent_steps_per_s"] / phys["agent_steps_per_s_limit"]
        frac_noop = noop["agent_steps_per_s"] / phys["agent_steps_per_s_limit"]
        report["presets"][preset] = {
            "bare_physics": phys,
            "single_env": single,
            "vector_env": vec,
            "vector_over_physics": frac,
            "vector_env_noop_filter": noop,
            "vector_noop_over_physics": frac_noop,
        }
        print(
            f"{preset:12s} {phys['physics_steps_per_s']:16.0f} {phys['agent_steps_per_s_limit']:14.0f} "
            f"{single['agent_steps_per_s']:15.0f} {vec['agent_steps_per_s']:15.0f} {frac:15.2f} "
            f"{noop['agent_steps_per_s']:13.0f} {frac_noop:9.2f}",
            flush=True,
        )
    if args.fidelity:
        report["fidelity"] = fidelity()
        print("fidelity:", json.dumps(report["fidelity"]), flush=True)
    if args.json:
        atomic_write(args.json, (json.dumps(report, indent=2) + "\n").encode())
    return report


def main(argv: Sequence[str] | None = None) -> dict:
    """The command line (``argv``, default ``sys.argv[1:]``): parse it into :class:`Args` and measure."""
    return run(
        bench, Args, prog="python benchmarks/bench_envs.py", argv=argv, description=__doc__.split("\n\n")[0]
    )


if __name__ == "__main__":
    main()
