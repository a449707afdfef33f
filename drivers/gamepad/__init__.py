"""The gamepad driver: HID, XInput/GIP over libusb and evdev pads, mapped onto face channels by a TOML file."""
