"""The benchmark's method names (no imports: the CLI's ``--help`` reads them)."""

CLASSICAL_METHODS = ("oracle", "nominal", "pd", "regressor")
LEARNED_METHODS = ("tldr", "maml", "anil", "coda")
RL_METHODS = ("sac", "ppo")
METHODS = CLASSICAL_METHODS + LEARNED_METHODS + RL_METHODS
ADAPTIVE_METHODS = ("regressor",) + LEARNED_METHODS
