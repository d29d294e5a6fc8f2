"""The paper's agents, one readable file each: ``ppo_belief`` (PPO over depth + belief), ``ppo_predict``
(the belief replaced by its argmax's one-hot image), ``ppo_gru`` (recurrent PPO over depth + tactile
readings), ``random_belief`` (random actions), ``greedy_belief`` and ``scripted`` (hand-written references).
Run them as scripts (``python agents/ppo_belief.py --help``). What they share: ``registry`` (the tasks and
agents), ``common`` (run folder, logs, checkpoints, resume, policy files, thread settings), ``ppo_core``
(input channels, encoders, GAE, the PPO loss) and ``episodes`` (the one episode loop). Load trained
policies with ``agents.evaluation.load_policy``; shipped ones live in ``agents/pretrained/``.

Imports run one way: ``tactile_bayes`` <- ``envs`` <- ``agents`` <- ``analysis`` <- ``paper_figures``;
the agent files never import each other (``ppo_predict``, a configuration of ``ppo_belief``, excepted)."""
