"""Measured frequency response of the DOB estimation error d~ = d - d_hat (the paper's Fig. 3).

`measure_dob_response` runs the real `DisturbanceObserver` (no copy of its equations) on an exactly
known mechanical motion driven by a sinusoidal disturbance d(t) = D sin(wt), and fits the steady-state
amplitude and phase of d~ at w by least squares. The load force is chosen as A x3 = k x1 + b x2, so
the model's spring and damper are cancelled and the motion is the closed form of m x2' = -d:

    x2(t) = D/(m w) cos(wt),   x1(t) = D/(m w^2) sin(wt).

The observer samples (x1, x2, x3) at t_k = k dt and d~_k = d(t_k) - d_hat_k, with d_hat_k the value it
returns for sample k (the one a controller would use at t_k). The result is compared with the derived
H(s) = s^2/(s^2 + (KP/m) s + KI/m) (`observer.error_tf`) and with the paper's (10), s^2/(s^2 + KP s + KI).

Sampling effect: the forward-Euler observer's d_hat_k tracks slow disturbances half a sample ahead of
d(t_k) (it matches the mean of d over the hold interval [t_k, t_k + dt]), so against d(t_k) the error is
about H(jw) - jw dt/2. That changes the gain by < 0.3 dB at dt = 1 ms but the phase by up to ~11 deg at
0.3 Hz, where |H| is tiny. `reference="interval"` measures d~ against that interval mean instead.
"""
from __future__ import annotations

import cmath
import math

import numpy as np

from eha_control.control.observer import DisturbanceObserver, error_gain_db, error_phase_deg, error_tf, error_tf_paper
from eha_control.model.eha import EHAParams

DEFAULT_FREQS_HZ: tuple[float, ...] = (0.3, 1.0, 2.0, 3.0, 5.0, 10.0, 30.0, 100.0)


def observer_poles(KP: float, KI: float, m: float) -> tuple[complex, complex]:
    """Roots of s^2 + (KP/m) s + KI/m, the poles of the derived error transfer function."""
    a, b = KP / m, KI / m
    r = cmath.sqrt(a * a - 4.0 * b)
    return (-a + r) / 2.0, (-a - r) / 2.0


def settle_time(KP: float, KI: float, m: float, n_tau: float = 15.0) -> float:
    """n_tau time constants of the slowest observer pole [s]."""
    sigma = min(-p.real for p in observer_poles(KP, KI, m))
    if sigma <= 0.0:
        raise ValueError(f"observer is not stable for KP={KP}, KI={KI}, m={m}")
    return n_tau / sigma


def _wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


def measure_point(
    model: EHAParams,
    KP: float,
    KI: float,
    dt: float,
    f_hz: float,
    amplitude: float = 1.0,
    n_tau: float = 15.0,
    min_window: float = 1.0,
    reference: str = "sample",
) -> complex:
    """Measured complex gain of d~/d at f_hz (steady state, sampled at dt).

    reference: "sample" compares d_hat_k with d(t_k); "interval" with the mean of d over [t_k, t_k + dt].
    """
    if reference not in ("sample", "interval"):
        raise ValueError(f"reference must be 'sample' or 'interval', not '{reference}'")
    interval = reference == "interval"
    m, A, k, b = model.m, model.A, model.k, model.b
    w = 2.0 * math.pi * f_hz
    D = amplitude
    v0, x0 = D / (m * w), D / (m * w * w)
    # Start the observer with x2_hat = x2(0), so d_hat(0) = 0 = d(0) and the transient is small.
    obs = DisturbanceObserver(model, KP, KI, x2_hat=v0)
    n_settle = math.ceil(settle_time(KP, KI, m, n_tau) / dt)
    n_periods = max(1, math.ceil(min_window * f_hz))
    n_win = max(8, round(n_periods / (f_hz * dt)))
    upd = obs.update
    t_win = np.empty(n_win)
    e_win = np.empty(n_win)
    for i in range(n_settle + n_win):
        t = i * dt
        s, c = math.sin(w * t), math.cos(w * t)
        x1, x2 = x0 * s, v0 * c
        x3 = (k * x1 + b * x2) / A
        d_hat = upd(x1, x2, x3, dt)
        j = i - n_settle
        if j >= 0:
            t_win[j] = t
            d = D * (c - math.cos(w * (t + dt))) / (w * dt) if interval else D * s
            e_win[j] = d - d_hat
    # d~ ~ G (cos(phi) sin(wt) + sin(phi) cos(wt)) + offset
    basis = np.column_stack((np.sin(w * t_win), np.cos(w * t_win), np.ones(n_win)))
    (ps, pc, _), *_ = np.linalg.lstsq(basis, e_win, rcond=None)
    return complex(ps, pc) / D


def measure_dob_response(
    model: EHAParams,
    KP: float,
    KI: float,
    dt: float,
    freqs_hz: list[float] | tuple[float, ...] = DEFAULT_FREQS_HZ,
    amplitude: float = 1.0,
    n_tau: float = 15.0,
    min_window: float = 1.0,
    reference: str = "sample",
) -> list[dict[str, float]]:
    """Measured vs analytic d~/d of `DisturbanceObserver` at each frequency.

    Per frequency: f_hz, w [rad/s], gain_db, phase_deg (measured), analytic_gain_db, analytic_phase_deg
    (derived `error_tf`), paper_gain_db, paper_phase_deg (the paper's (10)), and err_db = measured - analytic.
    The observer settles for n_tau slowest-pole time constants; the fit spans an integer number of periods,
    at least min_window seconds; `reference` as in `measure_point`.
    """
    rows: list[dict[str, float]] = []
    for f in freqs_hz:
        w = 2.0 * math.pi * f
        h = measure_point(model, KP, KI, dt, f, amplitude, n_tau, min_window, reference)
        ha = error_tf(KP, KI, model.m, w)
        hp = error_tf_paper(KP, KI, w)
        an_ph = error_phase_deg(ha)
        ph = an_ph + _wrap_deg(error_phase_deg(h) - an_ph)  # measured phase on the analytic branch
        rows.append({
            "f_hz": float(f),
            "w": w,
            "gain_db": error_gain_db(h),
            "phase_deg": ph,
            "analytic_gain_db": error_gain_db(ha),
            "analytic_phase_deg": an_ph,
            "paper_gain_db": error_gain_db(hp),
            "paper_phase_deg": error_phase_deg(hp),
            "err_db": error_gain_db(h) - error_gain_db(ha),
        })
    return rows


def format_table(rows: list[dict[str, float]]) -> str:
    """Plain-text table of `measure_dob_response` rows."""
    head = (f"{'f [Hz]':>8} {'w [rad/s]':>10} {'meas [dB]':>10} {'deriv [dB]':>10} {'(10) [dB]':>10} "
            f"{'meas-der':>9} {'meas [deg]':>10} {'deriv [deg]':>11}")
    lines = [head]
    for r in rows:
        lines.append(
            f"{r['f_hz']:8.3g} {r['w']:10.4g} {r['gain_db']:10.2f} {r['analytic_gain_db']:10.2f} "
            f"{r['paper_gain_db']:10.2f} {r['err_db']:9.3f} {r['phase_deg']:10.2f} {r['analytic_phase_deg']:11.2f}"
        )
    return "\n".join(lines)


def main() -> None:
    """Print the measured DOB error response for the default parameter file."""
    import time

    from eha_control.config import load_params

    p = load_params()
    model = EHAParams.from_dict({**p["controller_node"], "disturbance_enabled": False})
    dob = p["dob_node"]
    t0 = time.perf_counter()
    rows = measure_dob_response(model, float(dob["KP"]), float(dob["KI"]), 1.0 / float(dob["rate_hz"]))
    print(format_table(rows))
    print(f"({time.perf_counter() - t0:.2f} s)")


if __name__ == "__main__":
    main()
