"""The webcam driver: a FACS estimate of the face in front of the camera, from MediaPipe's models run in OpenCV."""
