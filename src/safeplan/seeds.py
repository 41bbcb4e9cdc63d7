"""Where every episode's seed comes from, so that training, validation and held-out
episodes never overlap.

- training: env copy ``k`` of training seed ``s`` is seeded ``ENV_SEED_STRIDE * s + k``
  (seeds below ``MAX_TRAINING_SEEDS``, so all below ``VALIDATION_SEED``);
- validation (choosing designs and weights): episode ``e`` is ``VALIDATION_SEED + e``;
- held-out (reporting only): episode ``e`` is ``EVAL_SEED + e``.
"""

ENV_SEED_STRIDE = 1000  # env copy k of training seed s is seeded 1000 * s + k
AGENT_SEED_STRIDE = 1000  # independent learner of AV a of seed s is seeded 1000 * s + a
VALIDATION_SEED = 50_000  # validation episodes: 50000 + e
EVAL_SEED = 100_000  # held-out episodes: 100000 + e
MAX_TRAINING_SEEDS = VALIDATION_SEED // ENV_SEED_STRIDE  # 50: their envs stay below validation
MAX_VALIDATION_EPISODES = EVAL_SEED - VALIDATION_SEED
