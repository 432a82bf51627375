"""cvarl.onboard."""
