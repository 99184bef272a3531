"""visirl_description: the Franka Panda and its cameras as the robot knows itself; no simulator, no rclpy.

What a real robot's description package (URDF, limits, frames, calibration) gives its planners and controllers,
so that the planner, the learners and the nodes never load the simulator:

- panda:      joint names, the command convention, position / velocity / effort limits, the home and IK rest
              poses, command clamping and validation, the URDF the chain is read from
- kinematics: the kinematic chain read from the URDF; differentiable forward kinematics in torch (PandaFK)
- cameras:    the cameras' calibration: the scene cameras as look-at pinholes (intrinsics and pose in the
              base frame), the wrist camera's mount and field of view with its pixel-ray casting
- actions:    the end-effector action space (a 5 Hz Cartesian step of the grasp frame, its yaw and the finger
              opening) and the damped least-squares IK that turns it into a joint command: the actuator of
              the AIRL agent, of the Cartesian visual MPC and of the dynamics model it learns
"""
