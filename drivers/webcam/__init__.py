"""The webcam driver: a FACS estimate and head pose of the face in front of the camera, from MediaPipe's models."""
