"""The paper's agents, one readable file each: ``ppo_belief`` (PPO over depth + belief), ``ppo_predict``
(the belief replaced by its argmax's one-hot image), ``ppo_gru`` (recurrent PPO over depth + tactile
readings) and ``random_belief`` (random actions). Run them as scripts (``python agents/ppo_belief.py
--help``); load trained policies with ``analysis.evaluate.load_policy``. Shipped policies live in
``agents/pretrained/``."""
