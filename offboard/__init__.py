"""cvarl.offboard."""
