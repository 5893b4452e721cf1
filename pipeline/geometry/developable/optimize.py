"""First-order optimisers for non-smooth energies, written as steppers so the flow can remesh between steps.

Thesis §7.3.1: "a combination of fixed-length and line-search based gradient descent, as well as
L-BFGS using the line search of Lewis and Overton". Each stepper takes the current point with its
energy and gradient and returns the next; ``reset()`` clears any memory (needed after remeshing,
subdivision or a change of energy, when the variables change meaning).

Lewis & Overton, "Nonsmooth optimization via quasi-Newton methods" (Math. Program. 2013): the weak
Wolfe conditions  f(x+td) ≤ f(x) + c1·t·gᵀd  (Armijo)  and  g(x+td)ᵀd ≥ c2·gᵀd  (curvature) are
enforced by bracketing (double the step while the curvature condition fails) and bisection (halve
towards the bracket once Armijo fails); this is well defined for piecewise smooth f.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

FunGrad = Callable[[np.ndarray], tuple[float, np.ndarray]]


@dataclass(frozen=True)
class StepResult:
    x: np.ndarray
    f: float
    g: np.ndarray
    step: float       # the step length t taken along the search direction
    evaluations: int  # energy+gradient evaluations spent
    ok: bool          # False if no acceptable step was found (x is then unchanged)


def weak_wolfe_search(fun: FunGrad, x: np.ndarray, f: float, g: np.ndarray, d: np.ndarray, t0: float,
                      c1: float = 1e-4, c2: float = 0.99, max_trials: int = 100,
                      t_min: float = 1e-12, t_max: float = 100.0) -> StepResult:
    """Lewis–Overton bracketing/bisection line search for the weak Wolfe conditions along ``d``."""
    slope = float(g @ d)
    if not slope < 0:
        return StepResult(x, f, g, 0.0, 0, False)
    lo, hi = 0.0, np.inf
    t = float(np.clip(t0, t_min, t_max))
    best = None
    for trial in range(1, max_trials + 1):
        x_t = x + t * d
        f_t, g_t = fun(x_t)
        if not np.isfinite(f_t) or f_t > f + c1 * t * slope:
            hi = t  # Armijo fails: the step is too long
        elif float(g_t @ d) < c2 * slope:
            lo = t  # curvature fails: the step is too short
            best = StepResult(x_t, f_t, g_t, t, trial, True)  # still a descent step
        else:
            return StepResult(x_t, f_t, g_t, t, trial, True)
        t = 0.5 * (lo + hi) if np.isfinite(hi) else 2.0 * lo
        if t < t_min or t > t_max:
            break
    if best is not None:
        return StepResult(best.x, best.f, best.g, best.step, trial, True)
    return StepResult(x, f, g, 0.0, trial, False)


@dataclass
class FixedStep:
    """Fixed-length gradient descent: x ← x − h g / ‖g‖_∞,b, so the vertex moving furthest moves h.

    ``block`` groups coordinates (3 for vertex positions) so the ∞-norm is taken over blocks; the
    step length h is then a distance, independent of the energy's scale.
    """

    step: float = 1e-3
    block: int = 3

    def reset(self, keep_scale: bool = False) -> None:
        pass

    def __call__(self, fun: FunGrad, x, f, g) -> StepResult:
        gmax = float(np.linalg.norm(g.reshape(-1, self.block), axis=1).max()) if len(g) else 0.0
        if gmax == 0:
            return StepResult(x, f, g, 0.0, 0, False)
        x_new = x - (self.step / gmax) * g
        f_new, g_new = fun(x_new)
        return StepResult(x_new, f_new, g_new, self.step, 1, bool(np.isfinite(f_new)))


@dataclass
class Backtracking:
    """Gradient descent with Armijo backtracking, each search starting from twice the last step."""

    c1: float = 1e-4
    shrink: float = 0.5
    initial: float = 1e-2
    max_trials: int = 60
    _last: float | None = None

    def reset(self, keep_scale: bool = False) -> None:
        if not keep_scale:
            self._last = None

    def __call__(self, fun: FunGrad, x, f, g) -> StepResult:
        gg = float(g @ g)
        if gg == 0:
            return StepResult(x, f, g, 0.0, 0, False)
        t = 2.0 * self._last if self._last else self.initial / np.sqrt(gg)
        for trial in range(1, self.max_trials + 1):
            x_t = x - t * g
            f_t, g_t = fun(x_t)
            if np.isfinite(f_t) and f_t <= f - self.c1 * t * gg:
                self._last = t
                return StepResult(x_t, f_t, g_t, t, trial, True)
            t *= self.shrink
        return StepResult(x, f, g, 0.0, self.max_trials, False)


@dataclass
class LBFGS:
    """Limited-memory BFGS (two-loop recursion, Nocedal & Wright Alg. 7.4) with the weak Wolfe search.

    Curvature pairs with sᵀy ≤ 0 (possible for non-smooth f) are skipped; a failed search resets
    the memory and retries once along −g.
    """

    memory: int = 8
    c1: float = 1e-4
    c2: float = 0.99
    max_trials: int = 100
    _s: list = field(default_factory=list)
    _y: list = field(default_factory=list)
    _last: float | None = None

    def reset(self, keep_scale: bool = False) -> None:
        """Forget the curvature pairs. ``keep_scale`` keeps the length of the last step, so the
        next gradient step starts from twice it instead of from 1e-2 (after a local remeshing the
        step scale is still meaningful even though the variables were renumbered)."""
        self._s.clear()
        self._y.clear()
        if not keep_scale:
            self._last = None

    def _gradient_step(self, g: np.ndarray) -> float:
        """Initial t along −g: twice the length of the last step taken, or 1e-2 for the first."""
        length = 2.0 * self._last if self._last else 1e-2
        return length / max(float(np.linalg.norm(g)), 1e-300)

    def direction(self, g: np.ndarray) -> np.ndarray:
        """−H g for the inverse-Hessian approximation H of the stored pairs (γ-scaled identity start)."""
        q = g.copy()
        alphas = []
        for s, y in zip(reversed(self._s), reversed(self._y)):
            rho = 1.0 / float(y @ s)
            a = rho * float(s @ q)
            q -= a * y
            alphas.append((rho, a))
        if self._s:
            s, y = self._s[-1], self._y[-1]
            q *= float(s @ y) / float(y @ y)
        for (s, y), (rho, a) in zip(zip(self._s, self._y), reversed(alphas)):
            b = rho * float(y @ q)
            q += (a - b) * s
        return -q

    def __call__(self, fun: FunGrad, x, f, g) -> StepResult:
        d = self.direction(g)
        t0 = 1.0 if self._s else self._gradient_step(g)  # quasi-Newton steps are naturally scaled
        res = weak_wolfe_search(fun, x, f, g, d, t0, self.c1, self.c2, self.max_trials)
        evals = res.evaluations
        if not res.ok and self._s:
            self.reset()
            d = -g
            res = weak_wolfe_search(fun, x, f, g, d, self._gradient_step(g), self.c1, self.c2, self.max_trials)
            evals += res.evaluations
        if res.ok:
            s, y = res.x - x, res.g - g
            if float(s @ y) > 1e-12 * float(np.linalg.norm(s) * np.linalg.norm(y)):
                self._s.append(s)
                self._y.append(y)
                if len(self._s) > self.memory:
                    self._s.pop(0)
                    self._y.pop(0)
            self._last = res.step * float(np.linalg.norm(d))
        return StepResult(res.x, res.f, res.g, res.step, evals, res.ok)


def make_optimizer(name: str, **options):
    """Stepper by name: ``"fixed"``, ``"backtracking"`` or ``"lbfgs"``."""
    table = {"fixed": FixedStep, "backtracking": Backtracking, "lbfgs": LBFGS}
    return table[name](**options)
