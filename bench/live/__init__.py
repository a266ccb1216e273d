"""`--live`: the bus served to Foxglove, and the address it listens on."""
