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

# 3D keypoints, with an RGB-D camera: each image keypoint lifted with the registered depth image and the
# camera's calibration (sensor_msgs/CameraInfo and the camera's pose on /tf). Empty without depth.
# Frame of `points`: the robot's base frame (panda_link0); empty when `points` is empty.
string points_frame_id
# Position of keypoint k in points_frame_id, m; K entries (as x, y and intensity), or none.
geometry_msgs/Point[] points
