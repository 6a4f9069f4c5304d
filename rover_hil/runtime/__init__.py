"""Runtime wiring: the two loops, their schedulers and clocks, the safety supervisor."""
