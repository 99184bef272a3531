# K image keypoints from the unsupervised keypoint detector (one message per camera frame).
#
# The arrays x, y and intensity have the same length K (the detector's number of keypoints);
# keypoint k is (x[k], y[k], intensity[k]). In the core code this is an array of shape (K, 3).

# Stamp and frame of the camera image the keypoints were computed from (copied from it unchanged).
std_msgs/Header header

# Size of that image in pixels; x and y below are in this image's pixel coordinates.
uint32 width
uint32 height

# Horizontal keypoint position in pixels, 0 = left edge, increasing to the right (float, sub-pixel).
float32[] x
# Vertical keypoint position in pixels, 0 = top edge, increasing downwards (float, sub-pixel).
float32[] y
# Keypoint presence in [0, 1]: the normalised heatmap mass (about 1 = clearly present, 0 = absent).
float32[] intensity
