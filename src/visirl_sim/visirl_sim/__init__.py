"""visirl_sim: the PyBullet Panda pick-and-place world, the scripted expert, and their nodes.

Core (no rclpy): config.SimConfig, panda_env.PandaPickPlaceEnv, robot (joint layout, IK), expert.ScriptedExpert,
dataset (bags -> arrays at 5 Hz). ROS shells: sim_node, expert_node. Recording: record (demos, collect).
"""

from visirl_sim._quiet import quiet_c_output

with quiet_c_output():  # pybullet prints its build time on import
    import pybullet  # noqa: F401
