"""trl_staterep.modules."""
