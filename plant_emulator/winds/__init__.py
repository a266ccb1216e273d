"""Winds: the spec grammar; step, sine, file, Dryden, Kaimal and IEC winds; the range rule."""
