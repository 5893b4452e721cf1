"""The develop flow's stopping rule (pipeline.geometry.developable.flow)."""

from types import SimpleNamespace

from pipeline.geometry.developable.flow import converged


def stop_rule(window=20, relative_decrease=1e-3, gradient_tolerance=1e-6):
    """The attributes converged() reads (the develop stage's StopRule, its defaults)."""
    return SimpleNamespace(window=window, relative_decrease=relative_decrease, gradient_tolerance=gradient_tolerance)


def test_stop_rule_ignores_remeshing_jumps():
    rule = stop_rule(window=3, relative_decrease=1e-2)
    # the optimiser keeps winning 5 % per step: not converged, whatever remeshing did to E
    assert not converged([0.05, 0.05, 0.05], 1.0, rule, gnorm=1.0, n=1)
    assert converged([1e-4, 1e-4, 1e-4], 1.0, rule, gnorm=1.0, n=1)
    assert converged([1.0], 1.0, stop_rule(gradient_tolerance=1e-3), gnorm=1e-6, n=4)
