"""The task: geometry, C3 blends, the plan, the phase machine (tau_0, t_0, t_f, t_d)."""
