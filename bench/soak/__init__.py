"""`bench soak`: the long lockstep run, its fault plans, its resource sampling, its report files."""
