"""Command-line interface: `delta4 ...`."""
