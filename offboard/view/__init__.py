"""The operator's view (``cvarl view``): the fleet live in a local web viewer (Rerun)."""
