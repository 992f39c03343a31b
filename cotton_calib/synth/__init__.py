"""Synthetic data with known answers: "physical" datasets with a withheld effect switched on
(:mod:`.withheld`), and hand-built stem heaps of known cone angle (:mod:`.cones`). Tests and benchmarks use
them; production code never imports from here."""
