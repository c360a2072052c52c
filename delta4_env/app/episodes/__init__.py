"""Episodes of controllers x scenarios x seeds: through the env (:mod:`.single`, any backend)
or as one batch on the analytic kernel (:mod:`.batched`); scenarios in :mod:`.scenarios`."""
