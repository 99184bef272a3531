# One decision of a planning node (mpc_node, agent_node), published right after the command it produced.

# stamp: the stamp of the camera image (keypoints) the decision was made from, copied unchanged, so that
# image stamp -> this message's arrival is the end-to-end latency; frame_id: the image's.
std_msgs/Header header

# "plan" (a new decision), "ramp" (a frame between decisions: the command on its way to the last decision),
# "hold" (watchdog: inputs stale, the arm held where it is).
string mode
# Episode (from /visirl/episode) and decision index within it (5 Hz decisions from 0).
uint32 episode
uint32 decision
# Wall-clock time the planner took for this decision, milliseconds.
float64 plan_ms
# The command published (8 values: 7 arm joints rad, finger m).
float64[] command
