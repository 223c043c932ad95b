"""Grey-box identification of the simulated robot from a `balbot experiment` recording: the
plant parameters that make the CasADi plant `balbot sim` runs (hil/plant, run-time
parameters) reproduce what the robot did.

The model. The recorded run is replayed in closed loop (hil/replay.py): the same firmware
law (``control_step``) against the plant, with the recorded references of every control
period as setpoints. Open-loop shooting with the recorded wheel goals as inputs was the
first idea, but the balancing robot is open-loop unstable (a pitch error doubles in ~0.1 s)
and those goals are the controller's reaction to the very states being fitted, so each
window would need all ~33 plant states (servo integrators, gear play, tyre bristles, the
IMU filter) free at its start; the closed loop is stable, so a single shooting interval
over the whole run stays near the recording when the parameters are right and drifts from
it in a way the parameters explain when they are not.

The cost. With ``y_c(k; theta)`` the replay's and ``r_c(k)`` the recording's column ``c``
at control period ``k``, after ``BURN_IN_S`` (the replay's own start transient)::

    S(theta) = sum_k sum_c ((y_c(k; theta) - r_c(k)) / sigma_c)^2

over ``c`` in COST (pitch, pitch rate, speed, yaw rate, both wheel goals), ``sigma_c`` each
column's scale (SCALES: roughly what sensor noise leaves between two runs of the same robot),
minimised by Levenberg-Marquardt on ``log(value / robot.toml's)`` (the IMU bias in
degrees), the Jacobian by forward differences (a replay per parameter, FD_STEP: the
quantised sensors make the cost rough below ~1 %) once and then by Broyden's rank-one
updates (a replay per iteration). The actuation latency moves the plant's goals by whole
plant steps (1 ms at 1 kHz), so it is not differentiable: a coarse grid at robot.toml's
robot first, then, each time the fit has converged, its two neighbours, moving while one
is better.

Uncertainty. Gauss-Newton: ``Cov = s^2 (J^T J)^-1`` at the optimum, ``s^2`` the residual
variance ``S / (N - n)``, times ``N / N_eff`` because the residuals of neighbouring periods
are correlated (``N_eff`` from the residuals' integrated autocorrelation); the latency's from
the cost's curvature over its grid, ``2 s^2 / S''``.

What is identifiable, and why (the experiment, host/experiment.py, is built for it):

- ``com_height`` and ``body_iyy``: accelerating needs a lean; the pendulum's response to the
  wheel's acceleration depends on ``m L / (I_yy + m L^2)`` alone, one number for two. The
  knee move changes L by a known amount (the leg geometry), giving a second such number;
  the two separate L and I_yy.
- ``body_mass``: the pendulum's response does not see the mass alone, but the wheels carry
  it: the servos' velocity error under the load (their finite P/I gains, the motor's
  torque-speed line) and the friction-to-inertia balance on the speed steps.
- ``viscous_friction``: the wheel-to-body torque proportional to their relative speed,
  largest in the steady parts of the speed steps and the yaw steps.
- ``velocity_i_gain`` (the servo's effective velocity response): the yaw steps load the
  servos without the pendulum; the chirp's phase.
- ``actuation_latency``: the chirp's phase at its higher frequencies and the balance loop's
  ringing.
- ``imu_pitch_bias_deg``: the robot balances with its CoM over the axle, so the pitch it
  reports while standing still is the bias (and the speed integrator's offset follows it).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from balbot.codegen.robot import Robot, load
from balbot.hil.replay import Recording, Replayer

__all__ = ["FREE", "COST", "SCALES", "Identified", "identify", "residuals"]

#: The continuous parameters fitted (robot.toml / --plant-param names), then the latency.
FREE = ("com_height", "body_mass", "body_iyy", "viscous_friction", "imu_pitch_bias_deg",
        "velocity_i_gain")
LATENCY = "actuation_latency"
ADDITIVE = frozenset({"imu_pitch_bias_deg"})        # fitted in degrees, not log
#: Column -> scale (its units): what noise leaves between two runs of the same robot.
SCALES = {"pitch": math.radians(0.05), "pitch_rate": math.radians(1.0), "v": 0.005,
          "yaw_rate": 0.01, "wheel_goal_l": 3.0, "wheel_goal_r": 3.0}
COST = tuple(SCALES)
BURN_IN_S = 0.5
#: Forward-difference step on log(value) (3 %): the replay's quantised sensors make the cost
#: rough below ~1 %, so the Jacobian is a secant over that scale.
FD_STEP = 0.03
MAX_STEP = 0.3          # at most 30 % (0.3 deg of bias) per iteration
REL_TOL = 2e-3          # stop when an iteration gains less than this of the cost
VALLEY_STEPS = (0.08, 0.16, 0.32)   # along a weak direction, in log(value)


@dataclass
class Identified:
    values: dict[str, float]                 # every FREE name and the latency
    sigma: dict[str, float]                  # 1-sigma, same units
    nominal: dict[str, float]
    cost: float
    cost_nominal: float
    replays: int
    seconds: float
    latency_profile: dict[float, float] = field(default_factory=dict)   # s -> cost


def _valid(rec: Recording, n: int) -> np.ndarray:
    k = np.arange(n)
    return (k * (rec.t[1] - rec.t[0]) >= BURN_IN_S) & rec.seen[:n]


def residuals(rec: Recording, out: dict[str, np.ndarray]) -> np.ndarray:
    """The weighted residual vector (a fallen, shorter replay: its missing periods cost as
    if the replay had been at 10 scales off)."""
    n = len(rec)
    got = len(out["pitch"])
    parts = []
    for c in COST:
        r = np.full(n, 10.0)
        r[:got] = (out[c] - rec.columns[c][:got]) / SCALES[c]
        parts.append(r[_valid(rec, n)])
    return np.concatenate(parts)


def _to_values(z: np.ndarray, nominal: Robot) -> dict[str, float]:
    return {n: (float(z[i]) if n in ADDITIVE else float(nominal[n] * math.exp(z[i])))
            for i, n in enumerate(FREE)}


def _neff_ratio(r: np.ndarray, blocks: int) -> float:
    """N / N_eff of residuals made of ``blocks`` equal column blocks: 1 + 2 sum of the mean
    autocorrelation up to its first zero."""
    m = len(r) // blocks
    acs = []
    for b in range(blocks):
        x = r[b * m:(b + 1) * m] - r[b * m:(b + 1) * m].mean()
        f = np.fft.rfft(x, 2 * m)
        ac = np.fft.irfft(f * np.conj(f))[:m]
        if ac[0] > 0:
            acs.append(ac / ac[0])
    if not acs:
        return 1.0
    ac = np.mean(acs, axis=0)
    lag = int(np.argmax(ac <= 0)) if np.any(ac <= 0) else len(ac)
    return float(max(1.0, 1 + 2 * ac[1:lag].sum()))


def identify(rec: Recording, *, nominal: Robot | None = None,
             progress: Callable[[str], None] = lambda _: None,
             max_iterations: int = 30) -> Identified:
    """Fit FREE and the latency to ``rec`` (module docstring)."""
    nominal = nominal or load()
    t_start = time.perf_counter()
    rp = Replayer(rec, nominal=nominal)
    dtp = 1.0 / nominal["plant_rate_hz"]
    count = [0]
    cache: dict[tuple, np.ndarray] = {}

    def res_at(z: np.ndarray, lat_steps: int) -> np.ndarray:
        key = (lat_steps, *np.round(z, 12))
        if key not in cache:
            vals = _to_values(z, nominal)
            vals[LATENCY] = lat_steps * dtp
            cache[key] = residuals(rec, rp.run(vals))
            count[0] += 1
        return cache[key]

    def cost(z: np.ndarray, lat: int) -> float:
        return float(np.sum(res_at(z, lat) ** 2))

    z = np.zeros(len(FREE))
    z[FREE.index("imu_pitch_bias_deg")] = nominal["imu_pitch_bias_deg"]
    lat0 = int(round(nominal[LATENCY] / dtp))
    cost_nominal = cost(z, lat0)
    progress(f"nominal robot: cost {cost_nominal:.4g}")
    # the latency, coarse then fine, at the nominal robot
    profile = {lat0: cost_nominal}
    for lat in range(3, 24, 5):
        profile[lat] = cost(z, lat)
    lat = min(profile, key=profile.get)
    progress(f"latency (coarse): {lat * dtp * 1e3:.0f} ms")

    lo = np.array([-20.0 if n in ADDITIVE else math.log(0.2) for n in FREE])
    hi = np.array([20.0 if n in ADDITIVE else math.log(5.0) for n in FREE])

    def jacobian(z: np.ndarray, lat: int, r: np.ndarray) -> np.ndarray:
        J = np.empty((len(r), len(FREE)))
        for i in range(len(FREE)):
            zz = z.copy()
            zz[i] += FD_STEP
            J[:, i] = (res_at(zz, lat) - r) / FD_STEP
        return J

    def lm(z: np.ndarray, lat: int, J: np.ndarray, iterations: int
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Levenberg-Marquardt on z at one latency, from the Jacobian J (measured by
        forward differences or carried over), updated by Broyden's rank-one formula (a
        replay per iteration, not one per parameter); measured again when an updated one
        misled; converged after three refused steps or a gain below REL_TOL."""
        lam, fresh, rejected = 1e-3, False, 0
        r = res_at(z, lat)
        for it in range(iterations):
            c0 = float(r @ r)
            g, H = J.T @ r, J.T @ J
            dz = np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-9), -g)
            dz *= min(1.0, MAX_STEP / max(1e-12, float(np.max(np.abs(dz)))))
            zn = np.clip(z + dz, lo, hi)
            rn = res_at(zn, lat)
            c1 = float(rn @ rn)
            step = zn - z
            if step @ step > 0:
                J = J + np.outer(rn - r - J @ step, step) / float(step @ step)
            if c1 < c0:
                z, r, lam, fresh, rejected = zn, rn, max(lam / 4, 1e-6), False, 0
            else:
                lam, rejected = lam * 8, rejected + 1
                if not fresh:
                    J, fresh = jacobian(z, lat, r), True
            progress(f"  {lat * dtp * 1e3:.0f} ms, iteration {it + 1}: cost "
                     f"{min(c0, c1):.4g}; " + ", ".join(
                         f"{n} {v:.4g}" for n, v in _to_values(z, nominal).items()))
            if (c1 < c0 and c0 - c1 < REL_TOL * c0) or rejected >= 3:
                break
        return z, r, J

    def valley(z: np.ndarray, lat: int, r: np.ndarray, J: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Line searches along the two least-determined directions of J^T J (the body's
        overall scale: mass, inertia and friction together, seen only through the servos'
        load), where the quantised replay's rough cost stalls Levenberg-Marquardt: the
        best of steps +-VALLEY_STEPS, then a few more iterations from there if it moved."""
        w, V = np.linalg.eigh(J.T @ J / np.maximum(1e-12, np.diag(J.T @ J)).max())
        moved = False
        for i in (0, 1):
            v = V[:, i] / np.max(np.abs(V[:, i]))
            c_best, z_best = float(r @ r), z
            for sgn in (1, -1):
                for h in VALLEY_STEPS:
                    zz = np.clip(z + sgn * h * v, lo, hi)
                    c = cost(zz, lat)
                    if c >= c_best:
                        break
                    c_best, z_best = c, zz
            if z_best is not z:
                z, r, moved = z_best, res_at(z_best, lat), True
                progress(f"  {lat * dtp * 1e3:.0f} ms, along a weak direction: cost "
                         f"{float(r @ r):.4g}; " + ", ".join(
                             f"{n} {v:.4g}" for n, v in _to_values(z, nominal).items()))
        if moved:
            z, r, J = lm(z, lat, jacobian(z, lat, r), max(4, max_iterations // 3))
        return z, r, J

    # the fit at the coarse latency, then at its neighbours from there (the latency
    # trades against the body's scale, so each is fitted, not just evaluated), moving
    # while a neighbour's fit is better
    z, r, J = lm(z, lat, jacobian(z, lat, res_at(z, lat)), max_iterations)
    profile[lat] = float(r @ r)
    progress(f"latency {lat * dtp * 1e3:.0f} ms: cost {profile[lat]:.4g}")
    z, r, J = valley(z, lat, r, J)
    profile[lat] = float(r @ r)
    fits = {lat: (z, J)}
    first = lat
    for direction in (-1, 1):
        moved = False
        while lat + direction >= 0:
            nl = lat + direction
            zn, rn, Jn = lm(z, nl, J.copy(), max(4, max_iterations // 3))
            profile[nl] = float(rn @ rn)
            fits[nl] = (zn, Jn)
            progress(f"latency {nl * dtp * 1e3:.0f} ms: cost {profile[nl]:.4g}")
            if profile[nl] >= profile[lat]:
                break
            lat, z, r, J, moved = nl, zn, rn, Jn, True
        if moved:
            break
    if lat != first:                # the weak directions again at the latency found
        z, r, J = valley(z, lat, r, J)
        profile[lat] = float(r @ r)
    for d in (-1, 1):    # the latency's curvature at the final robot (the profile's own
        if lat + d >= 0 and lat + d not in fits:       # where fitted, else evaluated)
            profile[lat + d] = cost(z, lat + d)
    r = res_at(z, lat)
    # Gauss-Newton covariance from the forward-difference Jacobian at the optimum
    J = jacobian(z, lat, r)
    n_res, n_par = len(r), len(FREE)
    s2 = float(r @ r) / max(1, n_res - n_par)
    s2 *= _neff_ratio(r, len(COST))
    try:
        cov = s2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov = np.full((n_par, n_par), np.inf)
    values = _to_values(z, nominal)
    sigma = {}
    for i, n in enumerate(FREE):
        sd = math.sqrt(max(cov[i, i], 0.0))
        sigma[n] = sd if n in ADDITIVE else values[n] * sd      # d value = value d log
    values[LATENCY] = lat * dtp
    curv = (profile[lat - 1] + profile[lat + 1] - 2 * profile[lat]) / dtp ** 2 \
        if lat >= 1 else math.nan
    sigma[LATENCY] = math.sqrt(2 * s2 / curv) if curv > 0 else math.inf
    return Identified(values, sigma, {n: float(nominal[n]) for n in (*FREE, LATENCY)},
                      cost(z, lat), cost_nominal, count[0], time.perf_counter() - t_start,
                      {k * dtp: v for k, v in sorted(profile.items()) if math.isfinite(v)})
