"""Logic that spans several rows or steps: keyword-only functions that take the session."""
