"""numpy and OpenCV only, no torch: files, the camera and frames, images, masks."""
