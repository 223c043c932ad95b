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

The replay's noise. A replay with the IMU's noise is a second, independent draw of it; the
replays here are noise-free (QUIET), so the residual holds the recording's noise alone
(on the CI case the cost at the hidden robot drops from 8700 to 6700, and its friction
x0.7 no longer fits better than its own). But the closed loop with quantised sensors
and the gears' play is chaotic: a change of 1e-9 in the body mass moves a replay by up to
0.1 deg of pitch and 1 cm/s later in the run (most in the yaw steps) and its cost by up to
+-15 %, as much as 10 % on the body's scale does. Each point's replay is therefore the mean
of ENSEMBLE members (a thousandth of the gyro's noise, enough to flip a few roundings): the
model's expected run, whose cost is smooth enough to fit (on the CI case the hidden robot
is the lowest of +-5 and 10 % on the body's scale and x0.7, x1.4 on the friction, though
by only ~5 % at +-5 %).

The cost. With ``y_c(k; theta)`` the replay's and ``r_c(k)`` the recording's column ``c``
at control period ``k``, after ``BURN_IN_S`` (the replay's own start transient)::

    S(theta) = sum_k sum_c ((y_c(k; theta) - r_c(k)) / sigma_c)^2

over ``c`` in COST (pitch, pitch rate, speed, yaw rate, both wheel goals), ``sigma_c`` each
column's scale (SCALES: roughly what sensor noise leaves between two runs of the same robot),
minimised by Levenberg-Marquardt on coordinates ``z`` (TO_LOG: logs of the values over
robot.toml's, the IMU bias in degrees; body_mass and body_iyy as the body's scale and their
ratio), the Jacobian by forward differences each iteration (FD_STEP: wide on the weak
coordinates, where the cost is rough at the percent level), every replay of an iteration
side by side in one mapped call per control period (Replayer.run_many: both cores, the
Python loop shared). The actuation latency moves the plant's goals by whole plant steps
(1 ms at 1 kHz), so it is not differentiable: a coarse grid at robot.toml's robot first,
then its two neighbours each iteration, a step taken at the better one when that is best.

Uncertainty. By draws: the recording is one draw of the IMU's noise and of the chaos above,
which no replay averages out. Replays of the found robot with the noise, each its own draw
(UNCERTAINTY_SEEDS), deviate from the model's expected run (the fit's) by ``e_k`` as such a
recording would; each would move the least-squares fit by ``d_k = -(J^T J)^-1 J^T e_k``
(the Jacobian at the optimum), and ``Cov = mean(d_k d_k^T)`` (six draws: a rough figure,
good to a factor of ~1.5). The latency's from the cost's curvature over its neighbours,
``2 s^2 / S''``, ``s^2 = S / (N - n)`` times ``N / N_eff`` (the residuals of neighbouring
periods are correlated: ``N_eff`` from their integrated autocorrelation). Both are
linearised, and along the friction and the servo gain the cost is flat and rough (on the
CI case the fit's cost 5984, the hidden robot's 6018 with the same ensemble): there they
come out 55-62 % and 4-10 % off with a printed 3 % and 1.5 %.

What is identifiable, and why (the experiment, host/experiment.py, is built for it).
The wheels are velocity-mode servos with a stiff loop: Velocity P Gain 2000 is 15.6 PWM per
0.229 rev/min, ~0.1 N m per unit of velocity error, and the I gain clears that error in
~60 ms, so the wheels follow their goals to about one unit of Present Velocity and one
encoder tick. With the wheel's rotation relative to the body prescribed so, the pitch's
equation (per unit of the body's mass) has the coefficients ``I_yy/m + (L + R)^2``,
``L R + R^2`` and ``g L``, plus the wheels' known inertia (~2 % of the total):

- ``com_height`` L and the ratio ``body_iyy / body_mass``: the lean needed to accelerate
  and the pendulum's ringing; the knee move changes L by a known amount (the leg
  geometry), which separates L from the ratio. Well determined.
- ``body_mass`` with ``body_iyy`` at their ratio (the body's scale): a near-symmetry of the
  pendulum, seen only through the wheels' known inertia and the servos' load, i.e. their
  velocity error of about a unit and a tick; the fit's weakest coordinate.
- ``viscous_friction``: acts on the wheel-to-body rotation the servos prescribe, so it is
  seen only in that same servo error, and there beside the load of the body; on the CI
  case not identified (x0.7 or x1.4 moves the cost about as much as the chaos does).
- ``velocity_i_gain``, the servos' effective velocity response: how fast that load error is
  cleared; the register value the firmware writes is known (robot.toml), so on a real
  robot this is the response that value gives (the servo's own filters, the motor's
  constants), fitted as that gain.
- ``actuation_latency``: the chirp's phase and the balance loop's ringing: exact.
- ``imu_pitch_bias_deg``: the robot balances with its CoM over the axle, so the pitch it
  reports while standing still is the bias (and the speed integrator's offset follows it).

What would break the body's scale symmetry (not done): the servos' Present Current (126)
or Present PWM (124) read with Present Velocity and Position (the same sync read, 4 bytes
more per servo) and sent in the telemetry at the control rate: the torque itself, so the
mass and the friction directly; a speed step that reaches the PWM limit (the acceleration
it then reaches is the absolute torque over the absolute inertia), unsafe while balancing;
or a known payload (payload_overrides: a second known change of the body).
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
FD_STEP = np.array([0.03, 0.1, 0.05, 0.15, 0.03, 0.05])
MAX_STEP = 0.3          # at most 30 % (0.3 deg of bias) per iteration
REL_TOL = 2e-3          # stop when an iteration gains less than this of the cost
LAMBDAS = (1e-3, 3e-2, 1.0)     # Levenberg-Marquardt damping factors tried each iteration
#: The replays are noise-free (the model's expected run): the recording's noise alone is
#: left in the residual, not a second, independent realisation of it.
QUIET = {"imu_gyro_noise_dps": 0.0, "imu_acc_noise_ug": 0.0, "imu_gyro_bias_walk_dps_rts": 0.0}
#: Each point's replay is the mean of these members (gyro noise, deg/s: the first quiet, the
#: others a thousandth of the chip's, enough to flip a few roundings): the quantised closed
#: loop with gear play is chaotic (a change of 1e-9 in the body mass moves the cost by 10 %),
#: so one replay is one draw of it; the members' mean is the model's expected run.
ENSEMBLE = (0.0, 1e-4, 2e-4)
UNCERTAINTY_SEEDS = (1, 2, 3, 4, 5, 6)     # noisy replays of the fit, for its covariance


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


def mean_run(outs: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The members' mean (COST columns), as long as the longest (a fallen member left out
    where it is missing)."""
    n = max(len(o["pitch"]) for o in outs)
    out = {}
    for c in COST:
        a = np.full((len(outs), n), np.nan)
        for i, o in enumerate(outs):
            a[i, :len(o[c])] = o[c]
        out[c] = np.nanmean(a, axis=0)
    return out


#: The fitted coordinates z -> log(value / robot.toml's) (the bias: degrees): the body's
#: scale z[1] moves body_mass and body_iyy together (the pendulum's near-symmetry: the
#: pendulum sees their ratio, only the servos' load the scale), z[2] their ratio alone.
TO_LOG = np.eye(len(FREE))
TO_LOG[FREE.index("body_iyy"), FREE.index("body_mass")] = 1.0


def _to_values(z: np.ndarray, nominal: Robot) -> dict[str, float]:
    lz = TO_LOG @ z
    return {n: (float(lz[i]) if n in ADDITIVE else float(nominal[n] * math.exp(lz[i])))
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

    def key(z: np.ndarray, lat: int, ens: tuple[float, ...]) -> tuple:
        return (ens, lat, *np.round(z, 12))

    def batch(points: list[tuple[np.ndarray, int]], ens: tuple[float, ...] = ENSEMBLE
              ) -> list[np.ndarray]:
        """The residuals at each (z, latency steps), the new ones replayed side by side."""
        todo = list(dict.fromkeys(key(z, lt, ens) for z, lt in points
                                  if key(z, lt, ens) not in cache))
        if todo:
            vals = []
            for k in todo:
                v = _to_values(np.array(k[2:]), nominal)
                vals += [{**v, **QUIET, LATENCY: k[1] * dtp, "imu_gyro_noise_dps": g}
                         for g in ens]
            outs = rp.run_many(vals)
            m = len(ens)
            for i, k in enumerate(todo):
                cache[k] = residuals(rec, mean_run(outs[i * m:(i + 1) * m]))
            count[0] += len(vals)
        return [cache[key(z, lt, ens)] for z, lt in points]

    def cost(z: np.ndarray, lat: int) -> float:
        r = batch([(z, lat)])[0]
        return float(r @ r)

    def show(z: np.ndarray) -> str:
        return ", ".join(f"{n} {v:.4g}" for n, v in _to_values(z, nominal).items())

    n_par = len(FREE)
    z = np.zeros(n_par)
    z[FREE.index("imu_pitch_bias_deg")] = nominal["imu_pitch_bias_deg"]
    lat0 = int(round(nominal[LATENCY] / dtp))
    # the latency, coarse, at the nominal robot
    grid = sorted({lat0, *range(3, 24, 5)})
    profile = {lt: float(r @ r) for lt, r in zip(grid, batch([(z, lt) for lt in grid]),
                                                  strict=True)}
    cost_nominal = profile[lat0]
    progress(f"nominal robot: cost {cost_nominal:.4g}")
    lat = min(profile, key=profile.get)
    progress(f"latency (coarse): {lat * dtp * 1e3:.0f} ms")

    lo = np.array([-20.0 if n in ADDITIVE else math.log(0.2) for n in FREE])
    hi = np.array([20.0 if n in ADDITIVE else math.log(5.0) for n in FREE])
    eye = np.eye(n_par)

    def around(z: np.ndarray, lat: int) -> tuple[np.ndarray, np.ndarray, dict[int, np.ndarray]]:
        """Residuals at (z, lat), their forward-difference Jacobian and the residuals at the
        latency's neighbours, in one batch."""
        nb = [lt for lt in (lat - 1, lat + 1) if lt >= 0]
        pts = [(z, lat)] + [(z + FD_STEP[i] * eye[i], lat) for i in range(n_par)] + \
            [(z, lt) for lt in nb]
        rs = batch(pts)
        r = rs[0]
        J = np.column_stack([(rs[1 + i] - r) / FD_STEP[i] for i in range(n_par)])
        return r, J, dict(zip(nb, rs[1 + n_par:], strict=True))

    def step(z: np.ndarray, J: np.ndarray, r: np.ndarray, lam: float) -> np.ndarray:
        H = J.T @ J
        dz = np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-9), -J.T @ r)
        dz *= min(1.0, MAX_STEP / max(1e-12, float(np.max(np.abs(dz)))))
        return np.clip(z + dz, lo, hi)

    # Levenberg-Marquardt: each iteration one batch for the Jacobian (and the latency's
    # neighbours at the same robot), one for the candidate steps (several damping factors
    # at this latency, and the Gauss-Newton step from the better neighbour's residual at
    # that latency): the best of them all is taken, the latency moving with the body's
    # scale it trades against; converged when none is better or the gain is below REL_TOL.
    r, J, nbr = around(z, lat)
    for it in range(max_iterations):
        c0 = float(r @ r)
        for lt, rn in nbr.items():
            profile[lt] = min(profile.get(lt, math.inf), float(rn @ rn))
        cands = [(step(z, J, r, lam), lat) for lam in LAMBDAS]
        if nbr:
            lt, rn = min(nbr.items(), key=lambda kv: float(kv[1] @ kv[1]))
            cands += [(z, lt), (step(z, J, rn, LAMBDAS[0]), lt)]
        costs = [float(x @ x) for x in batch(cands)]
        if min(costs) >= c0:        # none better: shorter and more damped steps once more
            dz = cands[0][0] - z
            more = [(np.clip(z + f * dz, lo, hi), lat) for f in (0.5, 0.25)] + \
                [(step(z, J, r, lam), lat) for lam in (10.0, 100.0)]
            cands += more
            costs += [float(x @ x) for x in batch(more)]
        best = int(np.argmin(costs))
        c1 = costs[best]
        zb, lb = cands[best] if c1 < c0 else (z, lat)
        progress(f"  iteration {it + 1}: cost {min(c0, c1):.4g} at {lb * dtp * 1e3:.0f} ms; "
                 + show(zb))
        if c1 >= c0:
            break
        z, lat = zb, lb
        r, J, nbr = around(z, lat)
        if c0 - c1 < REL_TOL * c0:
            break
    profile[lat] = float(r @ r)
    for lt, rn in nbr.items():          # the latency's curvature at the final robot
        profile[lt] = float(rn @ rn)
    # The covariance by draws: replays of the found robot with the IMU's noise, each its
    # own draw (UNCERTAINTY_SEEDS), deviate from the model's expected run as a recording
    # of it would (its noise and the chaos); each deviation e_k moves the least-squares
    # fit by d_k = -(J^T J)^-1 J^T e_k, and Cov = mean of d_k d_k^T.
    vals = {**_to_values(z, nominal), LATENCY: lat * dtp}
    draws = rp.run_many([vals] * len(UNCERTAINTY_SEEDS), seeds=list(UNCERTAINTY_SEEDS))
    count[0] += len(draws)
    n_res = len(r)
    s2 = float(r @ r) / max(1, n_res - n_par)
    try:
        Jp = np.linalg.solve(J.T @ J, J.T)
        d = np.array([-Jp @ (residuals(rec, o) - r) for o in draws])
        cov = TO_LOG @ (d.T @ d / len(d)) @ TO_LOG.T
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
    sigma[LATENCY] = math.sqrt(2 * s2 * _neff_ratio(r, len(COST)) / curv) if curv > 0 \
        else math.inf
    return Identified(values, sigma, {n: float(nominal[n]) for n in (*FREE, LATENCY)},
                      float(r @ r), cost_nominal, count[0], time.perf_counter() - t_start,
                      {k * dtp: v for k, v in sorted(profile.items()) if math.isfinite(v)})
