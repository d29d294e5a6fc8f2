"""Run the training and evaluation jobs behind the paper's tables and figures, resumably.

    python -m analysis.sweep --agents ppo-belief ppo-gru --tasks localization --seeds 1 2 3 \\
        --scenes uncluttered cluttered mesh --total-timesteps 200000 --episodes 10000
    python -m analysis.sweep ... --backend local --workers 2       # two jobs at a time on this machine
    python -m analysis.sweep ... --backend ray --address auto      # on a running Ray cluster

Jobs. One *train* job per (agent, task, seed) runs the agent's file (``agents/<agent>.py``) on
uncluttered scenes (the paper's protocol) into ``train/<agent>/<task>/s<seed>/``; one *eval* job per
(agent, task, seed, scene, noise level) runs ``analysis.evaluate`` on that run's exported policy (or,
with ``--source shipped``, on the shipped policy) into an evaluation JSON. ``random-belief``,
``greedy-belief`` (navigation) and ``scripted`` (drawer and localisation: the references that read
the truth) have no weights, so they have no train job and one eval job per cell. Every eval job
uses the same evaluation seed (``--eval-seed``, default above every 31-bit training-episode seed, so
never a training seed).
Policies are trained noise-free; the noise levels of ``--transition-noise`` / ``--observation-noise``
are applied at evaluation only.

Idempotent and resumable. A job is finished when its artefact exists and loads: for a train job the
final exported policy (``policy/config.json`` with ``"final": true`` whose weights match their
SHA-256) and the training curve ``curve.json``; for an eval job its JSON, at the sweep's evaluation seed
and with at least its ``--episodes`` (a smaller one is run again). A training run in the tree on another
training budget (``--total-timesteps``, ``--num-envs``, ``--num-steps``, recorded in its curve and its
checkpoint) stops the sweep with an error rather than be skipped or trained over. Finished jobs are skipped,
and so is a train job whose curve and evaluations are all there (its weights need not be committed); a
killed train job is restarted with ``--resume checkpoint.pt`` and continues the same curve. A failed
job stops the sweep (its log is named); run the same command again to go on.

Results tree (read by ``paper_figures/make_all.py``)::

    <results>/train/<agent>/<task>/s<seed>/{policy/, curve.json, checkpoint.pt, events.out.tfevents.*}
    <results>/eval/<agent>/<task>/<policy>/<scene>_tn<n_t>_on<sigma>.json
        (policy: s<seed>, shipped, random, greedy or scripted)
    <results>/logs/<job>.log

``checkpoint.pt`` and the TensorBoard events are large and not meant to be committed; ``curve.json``
holds what the figures need (evaluation success against environment steps and wall-clock).

Backends. ``local`` runs the jobs one after another, or ``--workers N`` at a time (each job is its own
process); ``ray`` submits each job as a Ray task (``ray.init(address=...)``), train jobs before the
evaluations that need them. On a multi-node cluster every node needs this package installed and
``--results`` on a filesystem all nodes share.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Annotated, Literal, get_args

import tyro

from agents.registry import AGENTS, ONLY_TASKS, TASK_IDS, TRAINED, WEIGHTLESS, Agent, Scene, Task
from tactile_bayes.cli import ArgumentError, UserError, require, run

PROG = "python -m analysis.sweep"
ROOT = Path(__file__).resolve().parents[1]
SCENES = get_args(Scene)
EVAL_SEED = 3_000_000_000  # training episodes are seeded below 2**31 (agents.ppo_belief.episode_seed)
AGENT_FILES = {a: AGENTS[a]["script"] for a in TRAINED}  # the training scripts, from agents/registry.py
JOB_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "MPLBACKEND": "Agg"}


def noise_tag(x: float) -> str:
    return f"{float(x):g}"


@dataclass(frozen=True)
class Job:
    kind: str  # "train" or "eval"
    agent: str
    task: str
    seed: int | None = None  # the training seed; None: the shipped policy (or a weightless agent)
    scene: str = "uncluttered"
    transition_noise: float = 0.0
    observation_noise: float = 0.0

    @property
    def policy_tag(self) -> str:
        if self.agent in WEIGHTLESS:
            return self.agent.split("-")[0]  # "random", "greedy", "scripted"
        return "shipped" if self.seed is None else f"s{self.seed}"

    @property
    def name(self) -> str:
        if self.kind == "train":
            return f"train-{self.agent}-{self.task}-s{self.seed}"
        return (
            f"eval-{self.agent}-{self.task}-{self.policy_tag}-{self.scene}"
            f"-tn{noise_tag(self.transition_noise)}-on{noise_tag(self.observation_noise)}"
        )


@dataclass(frozen=True)
class Budget:
    """What every job of one sweep shares: the training budget and the evaluation size."""

    total_timesteps: int = 200_000
    """environment steps per training run"""
    num_envs: int = 8
    """training: parallel environments"""
    num_steps: int = 64
    """training: steps per environment per PPO update"""
    eval_every: int = 25
    """training: evaluate the policy every this many updates"""
    eval_episodes: int = 64
    """training: episodes per evaluation during training"""
    final_eval_episodes: int = 200
    """training: episodes of the final evaluation"""
    episodes: int = 10_000
    """episodes per evaluation job"""
    eval_seed: int = EVAL_SEED
    """seed of every evaluation job (never a training episode's seed)"""
    eval_num_envs: int = 8
    """evaluation jobs: sub-environments of the vector env"""
    start_margin: int = 16
    """tabletop tasks: start square this many pixels inside the image (the envs' default, 16; 0: the
    whole-image variant, on which the committed Tables I-III were run); the drawer has none"""
    bootstrap_truncation: bool = False
    """training: bootstrap the value where the horizon truncates an episode (the agents' flag of that name;
    off, their default: the horizon ends the return); the whole image's runs were all bootstrapped"""


def train_dir(results: Path, agent: str, task: str, seed: int) -> Path:
    return Path(results) / "train" / agent / task / f"s{seed}"


def eval_path(results: Path, job: Job) -> Path:
    name = f"{job.scene}_tn{noise_tag(job.transition_noise)}_on{noise_tag(job.observation_noise)}.json"
    return Path(results) / "eval" / job.agent / job.task / job.policy_tag / name


def build_jobs(
    agents,
    tasks,
    seeds,
    scenes=("uncluttered",),
    transition_noises=(0.0,),
    observation_noises=(0.0,),
    source: str = "trained",
) -> list[Job]:
    """Train jobs (for ``source="trained"``) followed by eval jobs, in a fixed order, without duplicates.

    Noise levels are evaluated one at a time (the other at 0), on uncluttered scenes only, as in the
    paper's Table III; the drawer task has no scene presets, so it is evaluated on its own scene only."""
    for a in agents:
        if a not in AGENTS:
            raise ValueError(f"agents: unknown agent {a!r}; expected some of {list(AGENTS)}")
    for t in tasks:
        if t not in TASK_IDS:
            raise ValueError(f"tasks: unknown task {t!r}; expected some of {list(TASK_IDS)}")
    for s in scenes:
        if s not in SCENES:
            raise ValueError(f"scenes: unknown scene {s!r}; expected some of {list(SCENES)}")
    for s in seeds:
        if isinstance(s, bool) or not isinstance(s, int) or s < 0:
            raise ValueError(f"seeds: expected integers >= 0, got {s!r}")
    if source not in ("trained", "shipped"):
        raise ValueError(f"source: expected 'trained' or 'shipped', got {source!r}")
    for flag, levels, hi in (
        ("transition_noises", transition_noises, 1.0),
        ("observation_noises", observation_noises, float("inf")),
    ):
        for x in levels:
            if not 0.0 <= float(x) <= hi:
                raise ValueError(f"{flag}: expected values in [0, {hi}], got {x!r}")
    conditions = [(s, 0.0, 0.0) for s in scenes]
    conditions += [("uncluttered", float(x), 0.0) for x in transition_noises if x]
    conditions += [("uncluttered", 0.0, float(x)) for x in observation_noises if x]
    trains, evals = [], []
    for agent in agents:
        for task in tasks:
            if task not in ONLY_TASKS.get(agent, (task,)):
                continue  # a hand-written reference of another task
            if agent in WEIGHTLESS:
                policy_seeds = [None]
            elif source == "shipped":
                policy_seeds = [None]
            else:
                policy_seeds = list(seeds)
                trains += [Job("train", agent, task, s) for s in policy_seeds]
            for s in policy_seeds:
                for scene, tn, on in conditions:
                    if task == "drawer" and scene != "uncluttered":
                        continue
                    evals.append(Job("eval", agent, task, s, scene, tn, on))
    return list(dict.fromkeys(trains + evals))


# ---------------------------------------------------------------------------------------------------
# Is a job finished?


def final_policy_ok(policy_dir: Path) -> bool:
    """The exported policy exists, its weights match their checksum, and it is the final one."""
    from agents.common import read_policy_files

    if not (policy_dir / "config.json").is_file():
        return False
    try:
        config, _ = read_policy_files(policy_dir)
    except (OSError, ValueError, KeyError):
        return False
    return bool(config.get("final"))


def load_json(path: Path) -> dict | None:
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


# what makes two runs comparable
TRAINING_BUDGET = ("total_timesteps", "num_envs", "num_steps", "start_margin", "bootstrap_truncation")


def recorded_margin(recorded: dict, task: str) -> int | None:
    """The start margin a run's args or curve (or an evaluation JSON) of ``task`` was made at: None for
    the drawer; 0 where the record predates the option (the whole image was all there was)."""
    return None if task == "drawer" else int(recorded.get("start_margin") or 0)


class BudgetMismatch(UserError):
    """A finished or started training run in the results tree was trained on another budget."""


def flag(name: str, value) -> str:
    """A budget setting as its flag: ``--num-envs 8``, ``--no-bootstrap-truncation``."""
    dashed = name.replace("_", "-")
    if isinstance(value, bool):
        return f"--{dashed}" if value else f"--no-{dashed}"
    return f"--{dashed} {value}"


def check_training_budget(recorded: dict, budget: Budget, where: Path) -> None:
    """Raise :class:`BudgetMismatch` if ``recorded`` (a run's args or curve) has another training budget.

    Neither skipping such a run nor training over it is right: the first would mix budgets in one table
    silently, the second would destroy a finished run. Keys that ``recorded`` lacks are not compared,
    except the start margin, which is 0 there (:func:`recorded_margin`)."""
    recorded = dict(recorded)
    if "task" in recorded:
        recorded["start_margin"] = recorded_margin(recorded, recorded["task"])  # None for the drawer
    diff = {k: (recorded[k], getattr(budget, k)) for k in TRAINING_BUDGET
            if recorded.get(k) is not None and recorded[k] != getattr(budget, k)}  # fmt: skip
    if diff:
        said = ", ".join(f"{flag(k, v[0])} (this sweep asks {flag(k, v[1])})" for k, v in diff.items())
        raise BudgetMismatch(
            f"{where} holds a run trained with {said}: give the sweep that budget, or another --results"
        )


def is_done(job: Job, results: Path, budget: Budget) -> bool:
    """Whether ``job``'s artefact exists, loads and answers ``budget``.

    An evaluation counts when it used ``budget.eval_seed`` and at least ``budget.episodes`` episodes
    (else it is run again, and its JSON replaced). A finished training run on another training budget
    raises :class:`BudgetMismatch`."""
    if job.kind == "train":
        d = train_dir(results, job.agent, job.task, job.seed)
        curve = load_json(d / "curve.json")
        if not (final_policy_ok(d / "policy") and curve is not None and "step" in curve):
            return False
        check_training_budget(curve, budget, d)
        return True
    data = load_json(eval_path(results, job))
    if data is None or "mean_reward" not in data:
        return False
    margin = recorded_margin(data, job.task)
    if margin is not None and margin != budget.start_margin:
        raise BudgetMismatch(
            f"{eval_path(results, job)} holds an evaluation at --start-margin {margin} (this sweep asks "
            f"{budget.start_margin}): give the sweep that margin, or another --results"
        )
    return data.get("seed") == budget.eval_seed and int(data.get("episodes", 0)) >= budget.episodes


def to_run(jobs: list[Job], results: Path, budget: Budget) -> list[Job]:
    """The jobs still to run. A train job whose curve is there and whose evaluations in ``jobs`` are all
    finished is not needed either, so a clone with the curves and JSONs but not the weights retrains
    nothing."""

    def served(t: Job) -> bool:
        curve = load_json(train_dir(results, t.agent, t.task, t.seed) / "curve.json")
        deps = [
            j for j in jobs if j.kind == "eval" and (j.agent, j.task, j.seed) == (t.agent, t.task, t.seed)
        ]
        if curve is None or "step" not in curve:
            return False
        check_training_budget(curve, budget, train_dir(results, t.agent, t.task, t.seed))
        return all(is_done(j, results, budget) for j in deps)

    return [j for j in jobs if not is_done(j, results, budget) and not (j.kind == "train" and served(j))]


# ---------------------------------------------------------------------------------------------------
# Training curves from TensorBoard


def read_curve(run_dir: Path, tag: str = "eval/success") -> dict:
    """``{"step", "wall_s", "value"}`` of one scalar over a run's TensorBoard event files.

    Each resumed session writes its own events file; wall-clock counts each session from its first
    event and adds the sessions up, so pauses between sessions do not count. A later session replaces
    the earlier sessions' points at or after its first step (TensorBoard's purge on resume)."""
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

    points: dict[int, tuple[float, float]] = {}
    offset = 0.0
    sessions = []
    for f in sorted(Path(run_dir).glob("events.out.tfevents.*")):
        events = [e for e in EventFileLoader(str(f)).Load() if e.HasField("summary")]
        if events:
            sessions.append(events)
    sessions.sort(key=lambda ev: ev[0].wall_time)
    for events in sessions:
        t0 = events[0].wall_time
        first_step = min(e.step for e in events)
        points = {s: p for s, p in points.items() if s < first_step}
        end = 0.0
        for e in events:
            end = max(end, e.wall_time - t0)
            for v in e.summary.value:
                if v.tag == tag:
                    value = v.simple_value if v.HasField("simple_value") else float(v.tensor.float_val[0])
                    points[int(e.step)] = (offset + e.wall_time - t0, float(value))
        offset += end
    steps = sorted(points)
    return {
        "tag": tag,
        "step": steps,
        "wall_s": [round(points[s][0], 3) for s in steps],
        "value": [points[s][1] for s in steps],
    }


def write_curve(run_dir: Path, agent: str, task: str, seed: int) -> dict:
    from agents.common import LEGACY_DEFAULTS, read_policy_files
    from agents.episodes import write_json_atomic

    config, _ = read_policy_files(Path(run_dir) / "policy")
    trained = {k: config["args"].get(k) for k in TRAINING_BUDGET}
    trained["start_margin"] = recorded_margin(config["args"], task)
    # a policy from before the flag was trained with its legacy setting
    legacy = LEGACY_DEFAULTS["bootstrap_truncation"]
    trained["bootstrap_truncation"] = config["args"].get("bootstrap_truncation", legacy)
    curve = {"agent": agent, "task": task, "seed": seed, **trained, **read_curve(run_dir)}
    write_json_atomic(Path(run_dir) / "curve.json", curve)
    return curve


# ---------------------------------------------------------------------------------------------------
# Running one job


def job_command(job: Job, results: Path, budget: Budget) -> list[str]:
    py = sys.executable
    margin = [] if job.task == "drawer" else ["--start-margin", str(budget.start_margin)]
    if job.kind == "train":
        d = train_dir(results, job.agent, job.task, job.seed)
        ckpt = d / "checkpoint.pt"
        cmd = [py, str(ROOT / AGENT_FILES[job.agent]), "--no-progress"]
        if ckpt.is_file():
            return cmd + ["--resume", str(ckpt)]
        return cmd + [
            "--task", job.task, "--seed", str(job.seed), "--output-dir", str(d),
            "--total-timesteps", str(budget.total_timesteps), "--num-envs", str(budget.num_envs),
            "--num-steps", str(budget.num_steps), "--eval-every", str(budget.eval_every),
            "--eval-episodes", str(budget.eval_episodes),
            "--final-eval-episodes", str(budget.final_eval_episodes),
            flag("bootstrap_truncation", budget.bootstrap_truncation),
        ] + margin  # fmt: skip
    cmd = [
        py, "-m", "analysis.evaluate", "--agent", job.agent, "--task", job.task, "--scene", job.scene,
        "--episodes", str(budget.episodes), "--seed", str(budget.eval_seed),
        "--transition-noise", str(job.transition_noise), "--observation-noise", str(job.observation_noise),
        "--num-envs", str(budget.eval_num_envs), "--no-progress", "--json", str(eval_path(results, job)),
        *margin,
    ]  # fmt: skip
    if job.seed is not None and job.agent not in WEIGHTLESS:  # a policy this sweep trained
        cmd += ["--checkpoint", str(train_dir(results, job.agent, job.task, job.seed) / "policy")]
    return cmd


def run_job(job: Job, results: str | os.PathLike, budget: Budget) -> str:
    """Run one job to completion (unless already finished); returns "skipped" or "done".

    Raises ``RuntimeError`` naming the job and its log when the job's process fails."""
    results = Path(results)
    if is_done(job, results, budget):
        return "skipped"
    log = results / "logs" / f"{job.name}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    d = train_dir(results, job.agent, job.task, job.seed) if job.kind == "train" else None
    if d is not None:
        d.mkdir(parents=True, exist_ok=True)
        if (d / "checkpoint.pt").is_file():  # a resumed run keeps its own budget: it must be this one
            from agents.common import load_checkpoint  # a damaged file: the CheckpointError that names it

            check_training_budget(load_checkpoint(d / "checkpoint.pt")["args"], budget, d)
    if d is None or not final_policy_ok(d / "policy"):  # else the finished run only lacks its curve
        env = {
            **os.environ,
            **JOB_ENV,
            "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
        }
        with open(log, "a") as fh:
            proc = subprocess.run(job_command(job, results, budget), cwd=ROOT, env=env, stdout=fh,
                                  stderr=subprocess.STDOUT)  # fmt: skip
        if proc.returncode != 0:
            raise RuntimeError(f"{job.name} failed (exit {proc.returncode}); see {log}")
    if d is not None:
        write_curve(d, job.agent, job.task, job.seed)
    if not is_done(job, results, budget):
        raise RuntimeError(f"{job.name} ended without a loadable artefact; see {log}")
    return "done"


# ---------------------------------------------------------------------------------------------------
# Backends


def run_local(
    jobs: list[Job], results: Path, budget: Budget, workers: int = 1, progress: bool = True
) -> dict:
    from tqdm.auto import tqdm

    pending = to_run(jobs, results, budget)
    status = {j.name: "skipped" for j in jobs if j not in pending}
    with tqdm(total=len(pending), unit="job", desc="sweep", disable=not progress, dynamic_ncols=True) as bar:
        for phase in ("train", "eval"):  # evaluations need their trained policies
            todo = [j for j in pending if j.kind == phase]
            with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
                for job, st in zip(todo, pool.map(lambda j: run_job(j, results, budget), todo), strict=True):
                    status[job.name] = st
                    bar.set_postfix_str(job.name, refresh=False)
                    bar.update(1)
    return status


def run_ray(jobs: list[Job], results: Path, budget: Budget, address: str | None = None,
            progress: bool = True, init_kwargs: dict | None = None) -> dict:  # fmt: skip
    try:
        import ray
    except ImportError as err:
        raise RuntimeError('--backend ray needs Ray: pip install -e ".[ray]"') from err
    from tqdm.auto import tqdm

    started = not ray.is_initialized()
    if started:
        ray.init(address=address, **(init_kwargs or {}))
    remote = ray.remote(num_cpus=1)(run_job)
    todo = to_run(jobs, results, budget)
    status = {j.name: "skipped" for j in jobs if j not in todo}
    try:
        with tqdm(total=len(todo), unit="job", desc="sweep (ray)", disable=not progress) as bar:
            for phase in ("train", "eval"):  # evaluations need their trained policies
                refs = {remote.remote(j, str(results), budget): j for j in todo if j.kind == phase}
                pending = list(refs)
                while pending:
                    ready, pending = ray.wait(pending, num_returns=1)
                    job = refs[ready[0]]
                    status[job.name] = ray.get(ready[0])
                    bar.set_postfix_str(job.name, refresh=False)
                    bar.update(1)
    finally:
        if started:
            ray.shutdown()
    return status


@dataclass
class Args:
    agents: tuple[Agent, ...]
    """agents to train (except random-belief, greedy-belief and scripted, which have no weights) and
    evaluate; greedy-belief runs on navigation only, scripted (reads the truth) on the drawer and on
    localisation"""
    tasks: tuple[Task, ...]
    """tasks to train and evaluate on"""
    seeds: tuple[int, ...] = (1,)
    """training seeds"""
    scenes: tuple[Scene, ...] = ("uncluttered",)
    """scene presets every policy is evaluated on (the drawer only on its own)"""
    transition_noise: tuple[float, ...] = ()
    """extra transition-noise levels n_t to evaluate at (uncluttered, observation noise 0)"""
    observation_noise: tuple[float, ...] = ()
    """extra observation-noise levels sigma to evaluate at (uncluttered, transition noise 0)"""
    source: Literal["trained", "shipped"] = "trained"
    """evaluate the policies this sweep trains, or the shipped ones (no training)"""
    backend: Literal["local", "ray"] = "local"
    """run the jobs on this machine, or as Ray tasks"""
    address: str | None = None
    """Ray cluster address (e.g. auto, ray://host:10001); None: start a local Ray instance"""
    workers: int = 1
    """local backend: jobs at a time"""
    results: Path = ROOT / "results" / "sweep"
    """root of the results tree"""
    progress: bool = True
    """show a progress bar"""
    dry_run: bool = False
    """list the jobs and whether each is finished; run none"""
    budget: Annotated[Budget, tyro.conf.OmitArgPrefixes] = Budget()
    """the training budget and evaluation size every job shares"""


def check_args(a: Args) -> list[Job]:
    """The sweep's jobs, or a :class:`tactile_bayes.cli.ArgumentError` naming the flag of a bad value."""
    for flag in ("agents", "tasks", "seeds", "scenes"):
        require(len(getattr(a, flag)) > 0, f"--{flag}: expected at least one value")
    for f in fields(Budget):
        v = getattr(a.budget, f.name)
        if isinstance(v, bool):
            continue
        low = 0 if f.name in ("eval_seed", "start_margin") else 1
        require(v >= low, f"--{f.name.replace('_', '-')}: expected an integer >= {low}, got {v}")
    require(a.workers >= 1, f"--workers: expected an integer >= 1, got {a.workers}")
    m = a.budget.start_margin
    require(0 <= m <= 31, f"--start-margin: expected pixels in [0, 31], got {m}")
    require(
        all(0.0 <= x <= 1.0 for x in a.transition_noise),
        f"--transition-noise: expected probabilities in [0, 1], got {list(a.transition_noise)}",
    )
    require(
        all(0.0 <= x < float("inf") for x in a.observation_noise),
        f"--observation-noise: expected finite standard deviations >= 0, got {list(a.observation_noise)}",
    )
    try:
        return build_jobs(a.agents, a.tasks, a.seeds, a.scenes, a.transition_noise, a.observation_noise,
                          a.source)  # fmt: skip
    except ValueError as err:
        raise ArgumentError(str(err)) from err


def run_sweep(a: Args) -> dict:
    """Run (or with ``a.dry_run`` list) the jobs of ``a``; returns ``{job name: "done" | "skipped"}``."""
    jobs = check_args(a)
    results = Path(a.results).resolve()  # Ray workers do not share the driver's working directory
    if a.dry_run:
        todo = to_run(jobs, results, a.budget)
        for j in jobs:
            print(f"{'todo' if j in todo else 'done'}  {j.name}")
        return {}
    if a.backend == "ray":
        status = run_ray(jobs, results, a.budget, a.address, progress=a.progress)
    else:
        status = run_local(jobs, results, a.budget, a.workers, progress=a.progress)
    counts = {s: list(status.values()).count(s) for s in ("done", "skipped")}
    print(f"sweep: {counts['done']} jobs run, {counts['skipped']} already finished; results in {results}")
    return status


def main(argv: Sequence[str] | None = None) -> dict:
    """The command line (``argv``, default ``sys.argv[1:]``): parse it into :class:`Args` and run the sweep.

    A bad value is one line on stderr and exit status 2 (:func:`tactile_bayes.cli.run`)."""
    return run(run_sweep, Args, prog=PROG, argv=argv, description=__doc__.split("\n\n")[0])


if __name__ == "__main__":
    main()
