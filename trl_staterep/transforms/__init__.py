"""trl_staterep.transforms."""
