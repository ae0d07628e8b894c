"""Shared fixtures: short, cached simulations (the fast engine compiles once per session)."""

import matplotlib

matplotlib.use("Agg")
