"""Plant realistic bugs one at a time in a copy of the repository and report which tests catch them.

    python tools/plant_bugs.py                 # every mutant, each against its relevant test files
    python tools/plant_bugs.py --only localization_epsilon_2 finger1_copies_finger0
    python tools/plant_bugs.py --list

Not part of the CI suite (it runs the relevant test files once per mutant: 40 mutants, about seven
minutes on two CPU cores). The working tree is copied to a temporary directory once; each mutant
rewrites one file there by a regex (never by line number, so the script keeps working while the code
around the target moves), runs the mutant's test files in the copy with the copy first on
``sys.path``, and restores the file. A pattern that no longer matches is reported as NOT PLANTED, not
as caught. Tests that already fail on the unmodified copy are listed first and never count as catching
a mutant. Each catching test is printed with its failure message.

Exit status: 0 if every planted mutant was caught, 1 if any survived or could not be planted.
"""

from __future__ import annotations

import dataclasses
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

from tactile_bayes.cli import require, run

REPO = Path(__file__).resolve().parents[1]
ENV_TESTS = ("tests/test_task_definitions.py", "tests/test_envs_api.py")
TACTILE_TESTS = ("tests/test_tactile_channels.py", "tests/test_envs_physics.py", "tests/test_envs_api.py")
PRETRAINED_TESTS = (
    "tests/test_pretrained_integrity.py",
    "tests/test_models.py",
    "tests/test_pretrained_and_inputs.py",
)
DRAWER_TESTS = ("tests/test_task_definitions.py", "tests/test_envs_drawer.py")
METRIC_TESTS = ("tests/test_summarise.py", "tests/test_metrics.py")
SHIPPED_TESTS = ("tests/test_shipped_filter.py",)
PPO_MATHS_TESTS = ("tests/test_ppo_maths.py",)
SHARDS_TESTS = ("tests/test_shards.py",)
SUCCESS_TESTS = ("tests/test_success_reward.py", "tests/test_task_definitions.py", "tests/test_envs_api.py")
EVALUATE_TESTS = ("tests/test_success_reward.py", "tests/test_evaluate.py")


@dataclasses.dataclass(frozen=True)
class Mutant:
    name: str
    file: str
    # alternatives, tried in order: (regex, replacement); the first that matches exactly once is planted
    patterns: tuple[tuple[str, str], ...]
    tests: tuple[str, ...]
    note: str = ""


MUTANTS = (
    # -- the five of issue 13 ---------------------------------------------------------------------------
    Mutant(
        "localization_epsilon_2",
        "envs/tasks/localization.py",
        ((r"(?m)^EPSILON = 1\b", "EPSILON = 2"),),
        ENV_TESTS,
        "localisation reward at L1 <= 2",
    ),
    Mutant(
        "tabletop_default_max_steps_64",
        "envs/core/pipeline.py",
        ((r"default_max_steps: ClassVar\[int\] = 32\b", "default_max_steps: ClassVar[int] = 64"),),
        ENV_TESTS,
        "the tabletop tasks' default horizon 32 -> 64 (the drawer sets its own)",
    ),
    Mutant(
        "weights_checksum_disabled",
        "tactile_bayes/pretrained_format.py",
        ((r"if [^\n]*weights_sha256[^\n]*digest[^\n]*:", "if False:"),),
        PRETRAINED_TESTS,
        "the weights_sha256 comparison never fires",
    ),
    Mutant(
        "missing_checksum_accepted",
        "tactile_bayes/pretrained_format.py",
        ((r'if config\.get\("weights_sha256"\) is None:', "if False:"),),
        PRETRAINED_TESTS,
        "a config without weights_sha256 loads unchecked (needs issue 10's 'require the checksum')",
    ),
    Mutant(
        "summarise_default_epsilon_2",
        "tactile_bayes/metrics.py",
        ((r"(def summarise\([^)]*?epsilon: int = )1\b", r"\g<1>2"),),
        METRIC_TESTS,
    ),
    Mutant(
        "finger1_copies_finger0",
        "envs/core/pipeline.py",
        (
            (
                r"qv_idx = np\.array\(\[base\.state_qvel\(dof\) for dof in base\.finger_dof\]\)",
                "qv_idx = np.array([base.state_qvel(base.finger_dof[0])] * 2)",
            ),
            (r"(?m)^(\s*)(readings = [^\n]*\n)", r"\g<1>\g<2>\g<1>readings[..., 1] = readings[..., 0]\n"),
        ),
        TACTILE_TESTS,
        "the second finger's reading replaced by the first's",
    ),
    # -- others of the same kind ------------------------------------------------------------------------
    Mutant(
        "fingers_swapped",
        "envs/core/pipeline.py",
        ((r"for dof in base\.finger_dof\]", "for dof in base.finger_dof[::-1]]"),),
        TACTILE_TESTS,
        "channel 0 reads finger 1 and channel 1 finger 0",
    ),
    Mutant(
        "tactile_sign_flipped",
        "envs/core/pipeline.py",
        ((r"np\.clip\(r, -TACTILE_LIMIT", "np.clip(-r, -TACTILE_LIMIT"),),
        TACTILE_TESTS,
        "joint velocities reported with the opposite sign",
    ),
    Mutant(
        "navigation_epsilon_4",
        "envs/tasks/navigation.py",
        ((r"(?m)^EPSILON = 3\b", "EPSILON = 4"),),
        ENV_TESTS,
    ),
    Mutant(
        "navigation_epsilon_2",
        "envs/tasks/navigation.py",
        ((r"(?m)^EPSILON = 3\b", "EPSILON = 2"),),
        ENV_TESTS,
    ),
    Mutant(
        "no_termination_on_success",
        "envs/tasks/localization.py",
        ((r"return float\(success\), success\b", "return float(success), False"),),
        ENV_TESTS,
        "a localised episode does not end",
    ),
    Mutant(
        "truncation_one_step_late",
        "envs/core/pipeline.py",
        ((r"row\.steps >= self\.max_steps", "row.steps > self.max_steps"),),
        ENV_TESTS,
    ),
    Mutant(
        "image_edge_off_by_one",
        "envs/core/pipeline.py",
        (
            (r"inside = \(\(p >= 0\) & \(p < n\)\)", "inside = ((p >= 0) & (p <= n))"),
            (r"inside = \(\(path >= 0\) & \(path < n\)\)", "inside = ((path >= 0) & (path <= n))"),
        ),
        ENV_TESTS,
        "column/row 64 counted as on the image",
    ),
    Mutant(
        "drawer_default_max_steps_32",
        "envs/tasks/drawer.py",
        ((r"(?m)^MAX_STEPS = 16\b", "MAX_STEPS = 32"),),
        DRAWER_TESTS,
    ),
    Mutant(
        "drawer_open_threshold_2cm",
        "envs/tasks/drawer.py",
        ((r"(?m)^OPEN_THRESHOLD = 0\.05\b", "OPEN_THRESHOLD = 0.02"),),
        DRAWER_TESTS,
    ),
    Mutant(
        "summarise_coverage_not_strict",
        "tactile_bayes/metrics.py",
        ((r"above < q\b", "above <= q"),),
        METRIC_TESTS,
    ),
    Mutant(
        "default_filter_not_the_shipped_one",
        "envs/core/filters.py",
        ((r'DEFAULT_PREFERENCE = \("tabletop", ', "DEFAULT_PREFERENCE = ("),),
        SHIPPED_TESTS,
        "the environments silently default to a weaker filter",
    ),
    Mutant(
        "shipped_likelihood_scale_10x_too_small",
        "tactile_bayes/pretrained/tabletop/config.json",
        ((r'"likelihood_scale": (\d*\.?\d+)', lambda m: f'"likelihood_scale": {float(m.group(1)) / 10!r}'),),
        SHIPPED_TESTS,
        "a miscalibrated shipped filter (config edited, weights intact)",
    ),
    # -- issue 29: GAE, the PPO loss, reported success, evaluation accounting ---------------------------
    Mutant(
        "gae_truncation_not_bootstrapped",
        "agents/ppo_core.py",
        (
            (
                r"nonterminal = 1\.0 - terminated\[t\]\n",
                "nonterminal = (1.0 - terminated[t]) * (1.0 - truncated[t])\n",
            ),
        ),
        PPO_MATHS_TESTS,
        "a truncated step scored like a terminated one (no gamma V(s'))",
    ),
    Mutant(
        "gae_without_lambda",
        "agents/ppo_core.py",
        ((r"delta \+ gamma \* gae_lambda \* cont \* lastgaelam", "delta + gamma * cont * lastgaelam"),),
        PPO_MATHS_TESTS,
        "the advantage chain decays by gamma, not gamma * lambda",
    ),
    Mutant(
        "gae_chain_runs_through_truncation",
        "agents/ppo_core.py",
        ((r"cont = \(1\.0 - terminated\[t\]\) \* \(1\.0 - truncated\[t\]\)", "cont = 1.0 - terminated[t]"),),
        PPO_MATHS_TESTS,
        "a truncation does not stop the chain itself (only the masked autoreset row after it does)",
    ),
    Mutant(
        "gae_autoreset_row_not_zeroed",
        "agents/ppo_core.py",
        (
            (
                r"torch\.where\(valid\[t\], (delta \+ gamma \* gae_lambda \* cont \* lastgaelam), 0\.0\)",
                r"\g<1>",
            ),
        ),
        PPO_MATHS_TESTS,
        "autoreset rows get an advantage (the agents' updates skip those rows)",
    ),
    Mutant(
        "gae_rollout_end_not_bootstrapped",
        "agents/ppo_core.py",
        (
            (
                r"nextv = next_value if t == T - 1 else values\[t \+ 1\]",
                "nextv = torch.zeros_like(next_value) if t == T - 1 else values[t + 1]",
            ),
        ),
        PPO_MATHS_TESTS,
        "the rollout's cut scored as a termination (V(obs_T) dropped)",
    ),
    Mutant(
        "gae_last_row_skipped",
        "agents/ppo_core.py",
        ((r"for t in reversed\(range\(T\)\):\n(\s*)nextv", r"for t in reversed(range(T - 1)):\n\g<1>nextv"),),
        PPO_MATHS_TESTS,
        "the backward loop starts one row early: the last row's advantage stays 0",
    ),
    Mutant(
        "gae_returns_without_values",
        "agents/ppo_core.py",
        ((r"return advantages, advantages \+ values\b", "return advantages, advantages"),),
        PPO_MATHS_TESTS,
        "the value target is the advantage, not advantage + V",
    ),
    Mutant(
        "ppo_surrogate_min_not_max",
        "agents/ppo_core.py",
        ((r"pg_loss = torch\.max\(", "pg_loss = torch.min("),),
        PPO_MATHS_TESTS,
        "the optimistic side of the clipped surrogate",
    ),
    Mutant(
        "ppo_ratio_inverted",
        "agents/ppo_core.py",
        ((r"logratio = newlogprob - old_logprob", "logratio = old_logprob - newlogprob"),),
        PPO_MATHS_TESTS,
        "r = pi_old / pi",
    ),
    Mutant(
        "ppo_value_clip_min_not_max",
        "agents/ppo_core.py",
        ((r"v_loss = 0\.5 \* torch\.max\(v_unclipped", "v_loss = 0.5 * torch.min(v_unclipped"),),
        PPO_MATHS_TESTS,
        "the clipped value loss takes the smaller error",
    ),
    Mutant(
        "ppo_entropy_bonus_sign",
        "agents/ppo_core.py",
        (
            (
                r"loss = pg_loss - args\.ent_coef \* entropy_loss",
                "loss = pg_loss + args.ent_coef * entropy_loss",
            ),
        ),
        PPO_MATHS_TESTS,
        "entropy penalised instead of rewarded",
    ),
    Mutant(
        "ppo_adv_norm_not_centred",
        "agents/ppo_core.py",
        (
            (
                r"return \(advantages - advantages\.mean\(\)\) / \(advantages\.std\(\) \+ 1e-8\)",
                "return advantages / (advantages.std() + 1e-8)",
            ),
        ),
        PPO_MATHS_TESTS,
        "advantages scaled but not centred",
    ),
    Mutant(
        "ppo_adv_norm_of_one_sample",
        "agents/ppo_core.py",
        ((r"if len\(advantages\) < 2:\n\s*return advantages\n", ""),),
        PPO_MATHS_TESTS,
        "a one-sample minibatch normalised: std is NaN",
    ),
    Mutant(
        "localization_success_off_image",
        "envs/tasks/localization.py",
        (
            (
                r"return \(not row\.left\) and (pixel_distance\(row\.pixel, row\.estimate\) <= EPSILON)",
                r"return \g<1>",
            ),
        ),
        SUCCESS_TESTS,
        "leaving the image next to the belief's argmax reported as a success (reward 0)",
    ),
    Mutant(
        "navigation_success_off_image",
        "envs/tasks/navigation.py",
        (
            (
                r"return \(not row\.left\) and (pixel_distance\(row\.pixel, row\.goal\) <= EPSILON)",
                r"return \g<1>",
            ),
        ),
        SUCCESS_TESTS,
        "leaving the image within 3 of the goal reported as a success (reward 0)",
    ),
    Mutant(
        "drawer_success_is_grasped",
        "envs/tasks/drawer.py",
        ((r"return bool\(row\.opened\)", "return bool(row.grasped)"),),
        SUCCESS_TESTS,
        "any GRASP reported as a success, opened or not",
    ),
    Mutant(
        "sim_error_success_from_last_state",
        "envs/core/pipeline.py",
        ((r"\n\s*info\[\"is_success\"\] = False\n", "\n"),),
        SUCCESS_TESTS,
        "a sim error's end judged on the row's last state (issue 29's fix undone)",
    ),
    Mutant(
        "evaluate_mean_reward_not_percent",
        "agents/episodes.py",
        ((r'"mean_reward": float\(100\.0 \* r\.mean\(\)\)', '"mean_reward": float(r.mean())'),),
        EVALUATE_TESTS,
        "mean_reward as a fraction while the tables read it as x 100",
    ),
    Mutant(
        "evaluate_success_from_termination",
        "agents/episodes.py",
        ((r'successes\.append\(bool\(info\["is_success"\]\[i\]\)\)', "successes.append(bool(term[i]))"),),
        EVALUATE_TESTS,
        "vector evaluation counts every terminated episode as a success",
    ),
    Mutant(
        "evaluate_truncation_not_an_end",
        "agents/episodes.py",
        ((r"done = \(term \| trunc\) & live", "done = term & live"),),
        EVALUATE_TESTS,
        "a truncated episode runs on into the next one",
    ),
    Mutant(
        "evaluate_autoreset_step_counted",
        "agents/episodes.py",
        ((r"live = ~pending\b", "live = np.ones_like(pending)"),),
        EVALUATE_TESTS,
        "the autoreset step counted as a transition of the next episode",
    ),
    Mutant(
        "evaluate_end_kinds_swapped",
        "agents/episodes.py",
        ((r'\("failure" if terminated else "truncation"\)', '("truncation" if terminated else "failure")'),),
        EVALUATE_TESTS,
        "end_frequency's failure and truncation swapped",
    ),
    # -- issue 26: the sharded update --------------------------------------------------------------------
    Mutant(
        "shards_not_weighted_by_size",
        "agents/shards.py",
        ((r"term = g \* \(size / total\)", "term = g / len(grads)"),),
        SHARDS_TESTS,
        "shards' gradients averaged equally, though an odd minibatch splits unevenly",
    ),
    Mutant(
        "shards_replica_gradient_dropped",
        "agents/shards.py",
        ((r"grads = \[p\.grad\] \+ \[rp\[i\]\.grad for rp in replica_params\]", "grads = [p.grad]"),),
        SHARDS_TESTS,
        "only the calling thread's shard reaches the gradient",
    ),
    Mutant(
        "shards_replicas_not_synced",
        "agents/shards.py",
        ((r"\n(\s*)q\.copy_\(p\)\n", r"\n\g<1>pass\n"),),
        SHARDS_TESTS,
        "the worker replicas keep their first weights (the second minibatch's gradient is stale)",
    ),
)


def _ignore(_dir, names):
    skip = {".git", ".venv", ".ci-venv", "__pycache__", ".pytest_cache", ".ruff_cache", ".hypothesis", "runs"}
    return [n for n in names if n in skip or n.endswith(".egg-info")]


def _env(copy: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(copy) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.setdefault("OMP_NUM_THREADS", "1")
    env.setdefault("MKL_NUM_THREADS", "1")
    env.setdefault("MPLBACKEND", "Agg")
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    env["COLUMNS"] = "240"  # pytest cuts the short summary's messages to the terminal's width
    return env


def _check_imports_from_copy(copy: Path) -> None:
    code = "import envs, tactile_bayes, analysis; print(envs.__file__, tactile_bayes.__file__, analysis.__file__)"
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=copy, env=_env(copy), capture_output=True, text=True, check=True
    ).stdout.split()
    for f in out:
        if not Path(f).resolve().is_relative_to(copy.resolve()):
            raise SystemExit(f"the copy imports {f} from outside {copy}: mutants would not be tested")


_FAILED = re.compile(r"^(?:FAILED|ERROR) (\S+)", re.M)
_WHY = re.compile(r"^(?:FAILED|ERROR) (\S+) - (.*)$", re.M)


def _reasons(out: str) -> dict[str, str]:
    """The short test summary's message of each failed test (its assertion line), by test id."""
    return {t: why for t, why in _WHY.findall(out)}


def _run_tests(copy: Path, tests, timeout: float) -> tuple[set[str], str, float]:
    # addopts cleared: the project's own -q on top of this one would drop the closing counts
    cmd = [sys.executable, "-m", "pytest", "-o", "addopts=", "-q", "-rfE", "-p", "no:cacheprovider", *tests]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, cwd=copy, env=_env(copy), capture_output=True, text=True, timeout=timeout)
        out = proc.stdout + proc.stderr
    except subprocess.TimeoutExpired as err:
        out = f"TIMEOUT after {timeout:.0f} s\n{err.stdout or ''}"
        return {"<timeout>"}, out, time.perf_counter() - t0
    failed = set(_FAILED.findall(out))
    if proc.returncode not in (0, 1) and not failed:  # collection error, crash
        failed = {f"<pytest exit {proc.returncode}>"}
    return failed, out, time.perf_counter() - t0


_COUNTS = re.compile(r"(\d+) (passed|failed|errors?|skipped)\b")


def _summary(out: str) -> str:
    """pytest's closing counts, e.g. "58 passed, 2 failed"."""
    last = out.strip().splitlines()[-1] if out.strip() else ""
    return ", ".join(f"{n} {what}" for n, what in _COUNTS.findall(last))


def _plant(path: Path, mutant: Mutant) -> str | None:
    """Rewrite ``path`` with the first pattern that matches exactly once; the pattern used, or None."""
    src = path.read_text()
    for pattern, repl in mutant.patterns:
        matches = list(re.finditer(pattern, src))
        if len(matches) == 1:
            new = re.sub(pattern, repl, src, count=1)
            if new != src:
                path.write_text(new)
                return pattern
    return None


@dataclasses.dataclass
class Args:
    only: tuple[str, ...] = ()
    """mutant names to run (default: all; see --list)"""
    list: bool = False
    """list the mutants and exit"""
    timeout: float = 300.0
    """seconds per test run"""
    keep: bool = False
    """keep the temporary copy"""


def plant_all(args: Args) -> int:
    """Run the mutants ``args`` selects; returns the exit status (0: every planted mutant was caught)."""
    if args.list:
        for m in MUTANTS:
            print(f"{m.name:40s} {m.file:45s} {m.note}")
        return 0
    chosen = [m for m in MUTANTS if not args.only or m.name in args.only]
    unknown = set(args.only) - {m.name for m in MUTANTS}
    require(not unknown, f"--only: unknown mutant(s) {sorted(unknown)}; see --list")
    require(args.timeout > 0, f"--timeout: expected seconds > 0, got {args.timeout}")

    tmp = Path(tempfile.mkdtemp(prefix="plant_bugs_"))
    copy = tmp / "repo"
    shutil.copytree(REPO, copy, ignore=_ignore)
    try:
        _check_imports_from_copy(copy)
        all_tests = sorted({t for m in chosen for t in m.tests})
        baseline, out, secs = _run_tests(copy, all_tests, args.timeout * 2)
        print(f"baseline ({len(all_tests)} files, {secs:.0f} s, {_summary(out)}): {len(baseline)} failing")
        for t in sorted(baseline):
            print(f"    already failing: {t}")
        rows = []
        for m in chosen:
            path = copy / m.file
            original = path.read_bytes()
            used = _plant(path, m)
            if used is None:
                rows.append((m, "NOT PLANTED", [], 0.0))
                print(f"{m.name:40s} NOT PLANTED (no pattern matches {m.file} exactly once)", flush=True)
                continue
            try:
                failed, out, secs = _run_tests(copy, m.tests, args.timeout)
            finally:
                path.write_bytes(original)
            catchers = sorted(failed - baseline)
            status = "caught" if catchers else "SURVIVED"
            rows.append((m, status, catchers, secs))
            print(f"{m.name:40s} {status:9s} ({secs:4.0f} s, {_summary(out)})", flush=True)
            why = _reasons(out)
            for t in catchers:
                reason = f": {why[t][:160]}" if t in why else ""
                print(f"    {t}{reason}", flush=True)
        n_caught = sum(r[1] == "caught" for r in rows)
        print(f"\n{n_caught} of {len(rows)} mutants caught")
        for m, status, _, _ in rows:
            if status != "caught":
                print(f"  {status}: {m.name} ({m.file}: {m.note or 'see MUTANTS'})")
        return 0 if n_caught == len(rows) else 1
    finally:
        if args.keep:
            print(f"copy kept at {copy}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)


def main(argv: Sequence[str] | None = None) -> int:
    """The command line (``argv``, default ``sys.argv[1:]``): parse it into :class:`Args` and plant."""
    return run(plant_all, Args, prog="python tools/plant_bugs.py", argv=argv,
               description=__doc__.split("\n\n")[0])  # fmt: skip


if __name__ == "__main__":
    raise SystemExit(main())
