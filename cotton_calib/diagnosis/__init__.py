"""The sim-to-real gap: where it lies, which unmodelled effect causes it, how far it shrinks.

1. **Gap budget** (:mod:`.gap`): per condition and observable, physical − verification simulation, split by
   step (calibration residual, surrogate error) and by cause (noise floor, structural remainder), with its
   pattern across conditions and along the heap. Summary numbers only.
2. **Attribution** (:mod:`.attribution`): each candidate effect of the catalogue (:mod:`.effects`) fitted to
   the gaps with the base re-calibrated, ranked by the held-out gap it explains, with a bootstrap and an
   honest verdict; pure functions over signature tables.
3. **Re-verification** (:mod:`.reverify`, its statistics in :mod:`.shrinkage`): the top candidates added,
   re-calibrated and re-run — the measurement settles the verdict.

:mod:`.campaign` spends the simulation budget of steps 2–3 through the simulator seam; :mod:`.power` says what
the structural test could have detected; :mod:`.observations` reads the tables; :mod:`.text` and
:mod:`.plots` write the conclusion, :mod:`.verdict` its one-screen answer; :mod:`.diagnose` is the command's
entry point. See ``docs/diagnose.md``.
"""
