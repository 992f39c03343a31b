"""Matplotlib, headless: every figure of the tool is drawn through :func:`pyplot`."""

from __future__ import annotations


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt
