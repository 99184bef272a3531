# Ground truth only the simulator knows: object and gripper poses and where they appear in the image.
# For evaluation and bags ONLY; never an input of a policy (a real robot has no such topic).

# Stamp of the simulation step (the same stamp as that step's image and joint state).
std_msgs/Header header

# Names of the bodies below, in order: "small_cube", "big_cube", "gripper" (the grasp frame between the
# fingertips). Poses are in the world frame (robot base at the origin), metres and unit quaternions.
string[] names
geometry_msgs/Pose[] poses

# Image projection of each body's origin into the camera image of the same step (pixels, u right, v down).
float32[] pixel_u
float32[] pixel_v

# Distance between the two fingers (m, 0 = closed, 0.08 = fully open).
float64 finger_opening
