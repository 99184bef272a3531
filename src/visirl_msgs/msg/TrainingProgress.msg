# Progress of an offline training stage, published while it runs (e.g. by trainer_node).

# Wall-clock stamp of this report.
std_msgs/Header header

# Stage being trained, e.g. "keypoints", "dynamics", "irl:weighted", "airl".
string stage
# Iterations completed so far (outer iterations for IRL, optimiser steps otherwise).
uint32 iteration
# Total iterations planned for the stage; 0 when unknown.
uint32 total
# Current value of the main training loss (what the optimiser minimises).
float64 loss
# Further named scalars (loss terms, learning rate, held-out figures).
Metric[] metrics
