"""Optimisers: each reaches the minimiser of a smooth and of a non-smooth convex test function."""

import numpy as np
import pytest

from pipeline.geometry.developable.optimize import LBFGS, Backtracking, FixedStep, weak_wolfe_search


def rosenbrock(x):
    f = 100 * (x[1] - x[0] ** 2) ** 2 + (1 - x[0]) ** 2
    g = np.array([-400 * x[0] * (x[1] - x[0] ** 2) - 2 * (1 - x[0]), 200 * (x[1] - x[0] ** 2)])
    return f, g


def nonsmooth(x):
    """f = |x0| + 2|x1| + 0.5|x|²: convex, kinked at the minimiser 0."""
    f = abs(x[0]) + 2 * abs(x[1]) + 0.5 * x @ x
    g = np.array([np.sign(x[0]), 2 * np.sign(x[1])]) + x
    return f, g


def iterate(stepper, fun, x, steps):
    f, g = fun(x)
    for _ in range(steps):
        res = stepper(fun, x, f, g)
        if not res.ok:
            break
        if not isinstance(stepper, FixedStep):
            assert res.f <= f + 1e-12  # monotone descent
        x, f, g = res.x, res.f, res.g
    return x, f


def test_lbfgs_rosenbrock():
    x, f = iterate(LBFGS(), rosenbrock, np.array([-1.2, 1.0]), 200)
    assert np.allclose(x, [1, 1], atol=1e-6) and f < 1e-10


def test_lbfgs_nonsmooth_reaches_kink():
    x, f = iterate(LBFGS(), nonsmooth, np.array([1.3, -0.7]), 200)
    assert f < 1e-6


def test_backtracking_and_fixed_on_quadratic():
    A = np.diag([1.0, 10.0])
    quad = lambda x: (0.5 * x @ A @ x, A @ x)
    x, f = iterate(Backtracking(), quad, np.array([3.0, 1.0]), 500)
    assert f < 1e-10
    # fixed length h: converges to within O(h) of the minimiser, then oscillates
    x, f = iterate(FixedStep(step=1e-3, block=2), quad, np.array([3.0, 1.0]), 4000)
    assert np.linalg.norm(x) < 1e-2


def test_weak_wolfe_conditions_hold():
    x = np.array([-1.2, 1.0])
    f, g = rosenbrock(x)
    d = -g
    res = weak_wolfe_search(rosenbrock, x, f, g, d, t0=1.0)
    assert res.ok
    assert res.f <= f + 1e-4 * res.step * (g @ d)
    assert res.g @ d >= 0.99 * (g @ d)


def test_reset_clears_memory():
    opt = LBFGS()
    iterate(opt, rosenbrock, np.array([-1.2, 1.0]), 5)
    assert opt._s
    opt.reset()
    assert not opt._s and opt._last is None
    g = np.array([1.0, 2.0])
    assert np.allclose(opt.direction(g), -g)


def test_reset_keep_scale_forgets_pairs_but_not_the_step_length():
    opt = LBFGS()
    iterate(opt, rosenbrock, np.array([-1.2, 1.0]), 5)
    last = opt._last
    assert opt._s and last
    opt.reset(keep_scale=True)
    assert not opt._s and opt._last == last
    g = np.array([1.0, 2.0])
    assert np.allclose(opt.direction(g), -g)
    assert opt._gradient_step(g) == pytest.approx(2.0 * last / np.linalg.norm(g))
