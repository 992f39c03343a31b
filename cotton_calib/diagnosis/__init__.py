"""The sim-to-real gap: where it lies (gap budget), which unmodelled effect causes it (attribution over
effect signatures), how far it shrinks when that effect is added (re-verification), what the test could have
detected (power), and the verdict's text and plots. See ``docs/diagnose.md``."""
