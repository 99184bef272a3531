"""visirl_dynamics: learned dynamics in keypoint space (issue 5)."""
