"""Classical controllers of the paper as policies."""
