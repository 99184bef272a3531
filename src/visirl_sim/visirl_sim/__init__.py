"""visirl_sim: the PyBullet Panda pick-and-place world, the scripted expert, and their nodes (issue 3)."""
