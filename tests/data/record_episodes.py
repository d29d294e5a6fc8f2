"""Record seeded episodes of every task through the public API, for ``tests/test_recorded_episodes.py``.

``recorded_episodes.npz`` was written by this script run against the environments as they were before
the ``envs`` redesign (issue 8), so the test checks that the redesign changed no observation, reward,
termination, info field or belief, bit for bit::

    PYTHONPATH=<old tree> python tests/data/record_episodes.py --out tests/data/recorded_episodes.npz

Runs: ``gym.make`` of the three ids with the default (shipped) filter and with ``"uniform"``, and
``envs.make_vec`` of each id with three environments in every autoreset mode; actions are drawn from
fixed seeds, independently of what happens (the drawer's include GRASP), and the horizons are short,
so episodes end by success, by leaving the image, by GRASP and by truncation, at different times in
different rows. Depth images and beliefs are stored as SHA-256 digests of their bytes at every step
(and in full at a few steps, to show where a difference is); everything else in full.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import tempfile

import numpy as np

ENV_IDS = ("TactileLocalization-v0", "TactileNavigation-v0", "DrawerOpening-v0")
MODES = ("next_step", "same_step", "disabled")
NUM_ENVS = 3
SINGLE_EPISODES = 3
VECTOR_STEPS = 14
MAX_STEPS = {"TactileLocalization-v0": 10, "TactileNavigation-v0": 10, "DrawerOpening-v0": 8}
HASHED = ("depth", "belief")  # leaves stored as digests (and in full at FULL_EVERY steps)
FULL_EVERY = 7
WALK_SCENES = ("uncluttered", "drawer")
# The recording predates the start-on-the-table default: its tabletop episodes are the whole-image
# variant, which start_margin=0 keeps bit for bit.
TASK_KWARGS = {"TactileLocalization-v0": {"start_margin": 0}, "TactileNavigation-v0": {"start_margin": 0}}


def digest(a: np.ndarray) -> str:
    a = np.ascontiguousarray(a)
    return hashlib.sha256(str(a.dtype).encode() + str(a.shape).encode() + a.tobytes()).hexdigest()


def num_actions(env_id: str) -> int:
    return 5 if env_id == "DrawerOpening-v0" else 4


def action_stream(env_id: str, key: int, shape) -> np.ndarray:
    """Fixed actions for a run: uniform moves, and for the drawer GRASP with probability 0.15."""
    rng = np.random.default_rng([ENV_IDS.index(env_id), key])
    acts = rng.integers(0, 4, size=shape)
    if num_actions(env_id) == 5:
        acts = np.where(rng.random(shape) < 0.15, 4, acts)
    return acts.astype(np.int64)


def leaves(prefix: str, obj, out: dict) -> None:
    """Flatten observations and infos into ``name -> array``; objects that are not data are skipped."""
    if isinstance(obj, dict):
        for k in sorted(obj):
            leaves(f"{prefix}/{k}", obj[k], out)
        return
    if obj is None:
        return
    a = np.asarray(obj)
    if a.dtype == object:  # final_obs / final_info of SAME_STEP: one entry per row, None where absent
        for i, item in enumerate(a.ravel()):
            leaves(f"{prefix}[{i}]", item, out)
        return
    out[prefix] = a.copy()


class Recorder:
    """Collects the leaves of one run, step by step, into stacked arrays with the steps they occur at."""

    def __init__(self, name: str):
        self.name = name
        self.steps: dict[str, list] = {}
        self.values: dict[str, list] = {}
        self.t = 0

    def add(self, **parts) -> None:
        flat: dict[str, np.ndarray] = {}
        for k, v in parts.items():
            leaves(k, v, flat)
        for k, v in flat.items():
            last = k.rsplit("/", 1)[-1].split("[")[0]
            if last in HASHED:
                self._put(k + "#sha", np.array(digest(v)))
                if self.t % FULL_EVERY == 0:
                    self._put(k + "#full", v)
            else:
                self._put(k, v)
        self.t += 1

    def _put(self, k: str, v: np.ndarray) -> None:
        self.steps.setdefault(k, []).append(self.t)
        self.values.setdefault(k, []).append(v)

    def arrays(self) -> dict[str, np.ndarray]:
        out = {}
        for k, vals in self.values.items():
            out[f"{self.name}|{k}"] = np.stack(vals)
            out[f"{self.name}|{k}@t"] = np.array(self.steps[k], np.int16)
        return out


def single_run(env_id: str, filt) -> dict[str, np.ndarray]:
    import gymnasium as gym

    import envs  # noqa: F401  (registers the ids)

    name = f"single/{env_id}/{filt or 'default'}"
    rec = Recorder(name)
    env = gym.make(
        env_id, filter=filt, max_steps=MAX_STEPS[env_id], disable_env_checker=True, **TASK_KWARGS.get(env_id, {})
    )
    acts = action_stream(env_id, 1 if filt is None else 2, (SINGLE_EPISODES, MAX_STEPS[env_id]))
    for ep in range(SINGLE_EPISODES):
        obs, info = env.reset(seed=100 + ep)
        rec.add(kind=np.int8(0), obs=obs, info=info)
        for a in acts[ep]:
            obs, r, te, tr, info = env.step(int(a))
            rec.add(
                kind=np.int8(1),
                action=np.int64(a),
                obs=obs,
                reward=np.float64(r),
                terminated=te,
                truncated=tr,
                info=info,
            )
            if te or tr:
                break
    env.close()
    return rec.arrays()


def vector_run(env_id: str, mode: str, filt=None) -> dict[str, np.ndarray]:
    import envs

    name = f"vector/{env_id}/{mode}/{filt or 'default'}"
    rec = Recorder(name)
    vec = envs.make_vec(
        env_id, NUM_ENVS, autoreset_mode=mode, filter=filt, max_steps=MAX_STEPS[env_id], nthread=0,
        **TASK_KWARGS.get(env_id, {}),
    )
    acts = action_stream(env_id, 10 + MODES.index(mode), (VECTOR_STEPS, NUM_ENVS))
    obs, info = vec.reset(seed=200)
    rec.add(kind=np.int8(0), obs=obs, info=info)
    for t, a in enumerate(acts):
        obs, r, te, tr, info = vec.step(a)
        rec.add(kind=np.int8(1), action=a, obs=obs, reward=r, terminated=te, truncated=tr, info=info)
        if mode == "disabled":
            # DISABLED keeps reporting a finished row as finished: restart those twice in the run
            finished = te | tr
            if t in (5, 10) and finished.any():
                obs, info = vec.reset(options={"reset_mask": finished})
                rec.add(kind=np.int8(2), mask=finished, obs=obs, info=info)
    vec.close()
    return rec.arrays()


def walk_run(scene: str) -> dict[str, np.ndarray]:
    from analysis.walks import generate_walks

    rec = Recorder(f"walks/{scene}")
    for r in generate_walks(scene, 3, 40, actions=4, num_envs=2, transition_noise=0.1):
        rec.add(walk=r)
    return rec.arrays()


def record_all() -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for env_id in ENV_IDS:
        for filt in (None, "uniform"):
            out.update(single_run(env_id, filt))
        for mode in MODES:
            out.update(vector_run(env_id, mode))
        out.update(vector_run(env_id, "next_step", "uniform"))
    for scene in WALK_SCENES:
        out.update(walk_run(scene))
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True, help="the .npz to write")
    args = p.parse_args()
    import envs

    print("recording with", envs.__file__)
    arrays = record_all()
    d = os.path.dirname(os.path.abspath(args.out))
    fd, tmp = tempfile.mkstemp(dir=d, suffix=".npz")
    os.close(fd)
    np.savez_compressed(tmp, **arrays)
    np.load(tmp)  # only a file that loads replaces the old one
    os.replace(tmp, args.out)
    print(f"{len(arrays)} arrays, {os.path.getsize(args.out) / 1e6:.2f} MB -> {args.out}")


if __name__ == "__main__":
    main()
