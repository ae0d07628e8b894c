"""Shared fixtures: short, cached simulations (the fast engine compiles once per session)."""

import matplotlib

matplotlib.use("Agg")


def motion_then_rest(tissue, moving_s: float, rest_s: float):
    """Exact-state record: a multisine on jaw 2 for ``moving_s`` s, then its offset held for
    ``rest_s`` s (the jaws come to rest). Returns (moving part, whole record)."""
    import pandas as pd

    from microgrip.controller import OpenLoop
    from microgrip.signals import Constant, Multisine
    from microgrip.simulate import simulate

    a = simulate(tissue, OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10)), duration=moving_s)
    x0 = a[["theta2", "theta4", "theta2_dot", "theta4_dot"]].iloc[-1].to_numpy()
    b = simulate(tissue, OpenLoop(tau2=Constant(-1e-10)), duration=rest_s, initial_state=x0)
    b = b.iloc[1:].assign(t=b["t"].iloc[1:] + a["t"].iloc[-1])
    return a, pd.concat([a, b], ignore_index=True)
