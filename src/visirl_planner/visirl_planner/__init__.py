"""visirl_planner: gradient MPC, learned costs, bi-level IRL, AIRL + TD-MPC, MPC and trainer nodes (issues 5-6)."""
