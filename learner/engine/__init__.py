"""Independent jobs on the local process pool or on Ray."""
