"""cvarl.firmware_bridge."""
