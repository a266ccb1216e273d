"""`bench relearn`'s logic: relearning a theta from logged windows, and what it writes."""
