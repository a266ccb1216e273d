"""`bench fleet`: relearning every turbine, the simulated fleet, the engines' costs, the report."""
