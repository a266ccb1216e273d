"""RL-MCMC: the MH sampler, parallel chains, diagnostics, the training stages, throughput."""
