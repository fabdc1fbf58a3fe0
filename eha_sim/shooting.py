"""The model (7) with (6) simulated over many short windows at once, compiled: what identify's
output-error (multiple-shooting) fit evaluates for each trial of its parameters and window states.

Each window starts from its own state and runs the plant's integrator (`advance_kernel`, every rig
effect off: RK4 on the model's rhs with the supply clamp) with the recorded held current, one period
per sample; a command that reaches the valve during the period (a command delay) is two pieces: the
current before it over the period's first substeps, its own over the rest. ROS-free; numba is the
simulator's dependency, so eha_control imports this lazily.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from eha_sim.kernel import advance_kernel


@njit(cache=True)
def simulate_windows(starts: np.ndarray, lengths: np.ndarray, x0: np.ndarray, u: np.ndarray, u_early: np.ndarray,
                     n_early: np.ndarray, th: np.ndarray, A: float, k: float, Ps: float, dt: float, substeps: int
                     ) -> np.ndarray:
    """States (rows: x1, x2, x3) at every sample of every window, stacked window after window.

    Window w covers samples starts[w] .. starts[w] + lengths[w] - 1; it starts at x0[w] and is advanced
    one period per sample: u_early[i] over its first n_early[i] of `substeps` RK4 steps, then u[i] (n_early 0:
    u[i] held over the period). th: m, b, a, m_L, r, alpha, beta, G (identify's ALL)."""
    m, b, a, m_L, r, alpha, beta, g = th[0], th[1], th[2], th[3], th[4], th[5], th[6], th[7]
    out = np.empty((3, int(lengths.sum())))
    j = 0
    for w in range(len(starts)):
        x1, x2, x3 = x0[w, 0], x0[w, 1], x0[w, 2]
        for i in range(lengths[w]):
            out[0, j], out[1, j], out[2, j] = x1, x2, x3
            j += 1
            if i + 1 < lengths[w]:
                p = starts[w] + i
                ne, late = n_early[p], dt
                if ne > 0:
                    late = dt * (substeps - ne) / substeps
                    x1, x2, x3, _iv, _xv, _vv, _y, _vy = advance_kernel(
                        x1, x2, x3, 0.0, 0.0, 0.0, 0.0, 0.0, u_early[p], dt - late, ne, m, A, k, b, Ps, alpha,
                        beta, g, True, a, m_L, r, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
                if ne < substeps:
                    x1, x2, x3, _iv, _xv, _vv, _y, _vy = advance_kernel(
                        x1, x2, x3, 0.0, 0.0, 0.0, 0.0, 0.0, u[p], late, substeps - ne, m, A, k, b, Ps, alpha,
                        beta, g, True, a, m_L, r, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    return out
