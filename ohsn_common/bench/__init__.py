"""The benchmark harness: methods registry, episode runner, `ohsn bench`, figures."""
