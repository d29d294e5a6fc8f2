"""Evaluate the paper's agents: shipped policies, exported policies or training checkpoints.

    python -m analysis.evaluate --agent ppo-belief --task localization --scene uncluttered \\
        --episodes 500 --seed 20261216 --json results/eval_ppo_belief_localization.json

Without ``--checkpoint`` the shipped policy ``<agent>-<task>`` (``agents/pretrained/``) is used;
``--checkpoint`` takes an exported policy directory (``runs/<run>/policy``), its ``config.json``, or a
training ``checkpoint.pt`` (read with ``torch.load(weights_only=True)``). ``random-belief`` needs no
weights: uniform random actions, the belief filter deciding success. ``scripted`` (drawer and
localisation) reads the truth and plays its task's plan (``agents/scripted.py``): straight to the true
handle position, or across the objects from the true start pixel;
``greedy-belief`` (navigation only) heads from the belief's argmax straight for the goal
(``agents/greedy_belief.py``).

Actions: a trained policy *samples* from its action distribution (with its own generator, seeded by
``--seed``, so a run is reproducible); ``--deterministic`` takes the argmax instead. A deterministic
policy can cycle forever where the belief does not change (moving back and forth in free space), which
the sampled one escapes; the paper's agents are stochastic PPO policies.

The JSON has ``agent, task, scene, episodes, seed, transition_noise, observation_noise, success_rate,
mean_reward`` (mean episodic reward x 100, as in the paper's tables), ``reward_se`` (its standard error),
``mean_length, length_se``, ``steps_per_s`` (agent steps per second, policy and environment) and
``action_frequency`` (the share of the episodes' actions per action index, in the env's order: NORTH,
SOUTH, EAST, WEST, and GRASP on the drawer), and on the drawer ``success_by_handle``.

The command line over ``agents.evaluation`` (the library: ``load_policy``, ``evaluate``; its names are
importable from here too).
"""

from __future__ import annotations

from collections.abc import Sequence

from agents.evaluation import (  # noqa: F401  (the library's public names, as before)
    AGENTS,
    CONTACT_SPEED,
    EPISODE_ENDS,
    NUM_ACTIONS,
    ONLY_TASKS,
    TASK_IDS,
    WEIGHTLESS,
    Agent,
    Args,
    RandomBeliefPolicy,
    Scene,
    Task,
    check_args,
    contact_summary,
    end_of,
    evaluate,
    load_policy,
    run_evaluation,
    write_json_atomic,
)
from tactile_bayes.cli import run

PROG = "python -m analysis.evaluate"


def main(argv: Sequence[str] | None = None) -> dict:
    """The command line (``argv``, default ``sys.argv[1:]``): parse it into :class:`Args` and evaluate.

    A bad value is one line on stderr and exit status 2 (:func:`tactile_bayes.cli.run`)."""
    return run(run_evaluation, Args, prog=PROG, argv=argv, description=__doc__.split("\n\n")[0])


if __name__ == "__main__":
    main()
