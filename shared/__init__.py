"""cvarl.shared."""
