# Progress of one simulated episode, published by the simulator at every control step.

# Stamp (sim time when /clock is used) of the step this status describes.
std_msgs/Header header

# Episode counter since the simulator started, from 0.
uint32 episode
# Seed the episode was reset with; the same seed reproduces the same scene.
int64 seed
# Control step within the episode, from 0 (at the control rate, 30 Hz by default).
uint32 step
# Name of the current phase, e.g. "approach", "grasp", "lift", "place", "release", "done"
# (the scripted expert's phase machine; "policy" when a learned policy drives).
string phase
# True once the episode has ended (success, failure or step limit).
bool done
# True when the task succeeded (small cube released resting on the big cube). Meaningful once done.
bool success
# Why the episode failed or ended, empty while running or on success (e.g. "timeout", "cube_dropped").
string reason
