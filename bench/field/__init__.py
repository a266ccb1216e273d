"""`bench field`: the field loop, its held-out yardsticks, its report."""
