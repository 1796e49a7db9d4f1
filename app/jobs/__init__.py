"""Persistent jobs: the Job table is the truth; work runs in chunks that commit as they go."""
