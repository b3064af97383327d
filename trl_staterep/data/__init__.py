"""trl_staterep.data."""
