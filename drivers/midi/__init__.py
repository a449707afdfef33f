"""The MIDI driver: faders and knobs onto face channels, with soft takeover and an interactive learn mode."""
