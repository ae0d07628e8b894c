"""Shared fixtures: short, cached simulations (the fast engine compiles once per session)."""

import matplotlib

matplotlib.use("Agg")


def record(df, **kwargs):
    """A validated record of a simulated table (the one boundary every estimator path crosses)."""
    from microgrip.records import record_from_frame

    return record_from_frame(df, **kwargs)


def motion_then_rest(tissue, moving_s: float, rest_s: float, rate_sensor: bool = True):
    """Exact-state record: a multisine on jaw 2 for ``moving_s`` s, then its offset held for
    ``rest_s`` s (the jaws come to rest). Returns (moving part, whole record) as tables."""
    import pandas as pd

    from microgrip.controller import OpenLoop
    from microgrip.signals import Constant, Multisine
    from microgrip.simulate import simulate

    a = simulate(tissue, OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10)), duration=moving_s,
                 rate_sensor=rate_sensor)
    x0 = a[["theta2_true", "theta4_true", "theta2_dot_true", "theta4_dot_true"]].iloc[-1].to_numpy()
    b = simulate(tissue, OpenLoop(tau2=Constant(-1e-10)), duration=rest_s, initial_state=x0,
                 rate_sensor=rate_sensor)
    b = b.iloc[1:].assign(t=b["t"].iloc[1:] + a["t"].iloc[-1])
    return a, pd.concat([a, b], ignore_index=True)
