"""The offline simulator, controllers evaluated on many cases, the rollout as a reward."""
