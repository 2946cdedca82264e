"""What the tests and the benches share: the HIL harness (the real programs
over loopback), a lossy UDP relay, the loopback probe."""
