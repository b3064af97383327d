"""trl_staterep.planning."""
