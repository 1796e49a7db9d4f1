"""What the tests share: accounts, synthetic survey bundles, and the PostgreSQL + RQ servers of a run."""
