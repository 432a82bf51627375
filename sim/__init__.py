"""cvarl.sim."""
