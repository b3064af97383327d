"""trl_staterep.objectives."""
