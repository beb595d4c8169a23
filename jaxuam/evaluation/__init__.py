"""Flying controllers and counting what happened: the rollout engine, its log, the tally."""
