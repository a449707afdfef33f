"""The projection daemon: merge driver frames, project them onto the manifold, publish over ZeroMQ and OSC."""
