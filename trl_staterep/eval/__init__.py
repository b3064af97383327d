"""trl_staterep.eval."""
