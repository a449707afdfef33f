"""Input device drivers and the host that runs them: each driver reads one device and publishes raw frames."""
