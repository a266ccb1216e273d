"""Dynamic programming over rotor speed: the backward pass, the oracle, the causal MPC."""
