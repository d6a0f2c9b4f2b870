"""Maps for the planner and the state: the privileged global ESDF and rolling local maps."""
