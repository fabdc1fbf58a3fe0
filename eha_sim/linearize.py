"""Sampled closed-loop linearization: the Jacobian of one control period, by finite differences.

It runs the real plant integrator and the real controller, so it measures what the code does
(zero-order hold, the hydraulic mode between samples, the controller's own integrator).
"""
from __future__ import annotations

import copy

import numpy as np

from eha_control.control.controller import Gains, TrackingController
from eha_control.model.eha import EHAParams
from eha_sim.plant import EHAPlant

# Perturbation sizes per state: x1 [m], x2 [m/s], x3 [Pa], e0 [m s]
_DELTA = (1e-7, 1e-5, 1e2, 1e-10)


def closed_loop_jacobian(plant_p: EHAParams, model: EHAParams, gains: Gains, dt: float, substeps: int) -> np.ndarray:
    """Jacobian of z_k -> z_{k+1}, z = (x1, x2, x3, e0), about rest with zero reference."""
    ref = (0.0, 0.0, 0.0, 0.0)

    def one_period(z: np.ndarray) -> np.ndarray:
        ctl = TrackingController(model, gains, dt)
        ctl.e0 = float(z[3])
        plant = EHAPlant(copy.copy(plant_p), substeps)
        plant.reset(float(z[0]), float(z[1]), float(z[2]))
        u = ctl.step(ref, plant.x1, plant.x2, plant.x3, 0.0)
        plant.advance(u, dt)
        return np.array([plant.x1, plant.x2, plant.x3, ctl.e0])

    jac = np.zeros((4, 4))
    for j, h in enumerate(_DELTA):
        dz = np.zeros(4)
        dz[j] = h
        jac[:, j] = (one_period(dz) - one_period(-dz)) / (2.0 * h)
    return jac


def spectral_radius(jac: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(jac))))
