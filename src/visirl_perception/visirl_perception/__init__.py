"""visirl_perception: unsupervised keypoint detector, its training and the keypoint node (issue 4)."""
