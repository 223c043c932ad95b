"""The OpenCR IMU as its IMU library reports it (plant only): attitude with the on-board
filter's lag and a bias, in degrees; gyro in raw LSB; noise supplied by the caller (CasADi
has no random numbers: the simulator and the emulator each draw standard normals from a
seed)."""

from __future__ import annotations

import math

import casadi as ca
from balbot.codegen.robot import Robot
from balbot.codegen.units import Units

__all__ = ["filter_dot", "readings"]


def filter_dot(robot: Robot, pitch, roll, pitch_f, roll_f):
    t = robot["imu_filter_lag"]
    return ca.vertcat((pitch - pitch_f) / t, (roll - roll_f) / t)


def readings(robot: Robot, pitch_f, roll_f, roll_rate, pitch_rate, yaw_rate, noise, rnd):
    un = Units(robot)
    sig_a, sig_g = robot["imu_angle_noise_deg"], robot["imu_gyro_noise_dps"]
    lsb = robot["gyro_lsb_per_dps"]
    return ca.vertcat(
        un.rad_to_deg(roll_f) + robot["imu_roll_bias_deg"] + sig_a * noise[0],
        un.rad_to_deg(pitch_f) + robot["imu_pitch_bias_deg"] + sig_a * noise[1],
        rnd(un.gyro_raw(roll_rate) + sig_g * lsb * noise[2]),
        rnd(un.gyro_raw(pitch_rate) + sig_g * lsb * noise[3]),
        rnd(un.gyro_raw(yaw_rate) + sig_g * lsb * noise[4]),
    )


# --- the raw sensor and OpenCR's IMU library on top of it ----------------------------------
# Board IMU (ICM-20648 / MPU-9250) as the IMU library configures it: accelerometer +-2 g
# (ICM20648_ACCEL_FULLSCALE_2G / MPU9250_FSR_2G: 16384 LSB/g, robot.toml accel_lsb_per_g;
# the library's aRes = 8/32768 is wrong for that range, but Madgwick normalises the vector
# so its attitude does not care), gyro +-2000 deg/s (16.4 LSB per deg/s).
def update_hz(robot: Robot) -> float:
    """The rate cIMU::update() samples at: hal_opencr calls imu.begin(2 * control_rate_hz)."""
    return 2.0 * robot["control_rate_hz"]


def boot_us(robot: Robot) -> int:
    """Robot time from power-on until setup() returns: cIMU::begin() blocks through the
    512-sample gyro calibration (CAL_COUNT samples at update_hz)."""
    return int(CAL_COUNT * round(1e6 / update_hz(robot)))


CAL_COUNT = 512          # MPU_CALI_COUNT: gyro zero = (sum of 512 readings) >> 9
GYRO_TAPS = 3            # FILTER_NUM: moving average of the calibrated gyro
GYRO_DEADBAND = 3        # |average| <= 3 LSB reads 0
MADGWICK_BETA = 0.1      # betaDef
# the chip's DLPF (two states per word: accel x y z, gyro x y z) and whether it has run
DLPF_STATES = [f"lpf{k}_{s}{a}" for k in (1, 2) for s in "ag" for a in "xyz"]
CIMU = ["q0", "q1", "q2", "q3", "h1_x", "h1_y", "h1_z", "h2_x", "h2_y", "h2_z",
        "cal", "gsum_x", "gsum_y", "gsum_z", "gzero_x", "gzero_y", "gzero_z",
        *DLPF_STATES, "lpf_on"]
NCIMU = len(CIMU)
N_LIBRARY = CIMU.index(DLPF_STATES[0])   # the IMU library's own state comes first
NWHITE = 6               # standard normals per sample: accel x, y, z, gyro x, y, z
NWALK = 3                # gyro bias random walk x, y, z: standard Wiener processes (sqrt(s))
NRAW_NOISE = NWHITE + NWALK   # the raw_noise input: the white noise, then the walk


def mount_offset(robot: Robot):
    """(pitch, roll) rad of the board against the body: imu_pitch/roll_bias_deg."""
    return (math.pi / 180 * robot["imu_pitch_bias_deg"],
            math.pi / 180 * robot["imu_roll_bias_deg"])


def _rot(yaw, pitch, roll):
    """Body to world: yaw about z, then pitch about y (forward lean positive), then roll
    about x (left side up positive). Body axes x forward, y left, z up = the board's axes."""
    cz, sz, cy, sy, cx, sx = (ca.cos(yaw), ca.sin(yaw), ca.cos(pitch), ca.sin(pitch),
                              ca.cos(roll), ca.sin(roll))
    Rz = ca.vertcat(ca.horzcat(cz, -sz, 0), ca.horzcat(sz, cz, 0), ca.horzcat(0, 0, 1))
    Ry = ca.vertcat(ca.horzcat(cy, 0, sy), ca.horzcat(0, 1, 0), ca.horzcat(-sy, 0, cy))
    Rx = ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, cx, -sx), ca.horzcat(0, sx, cx))
    return ca.mtimes([Rz, Ry, Rx])


def raw_readings(robot: Robot, x, xdot, pose, mount_dz, noise, rnd):
    """Raw accelerometer and gyro words (int16 LSB) at the board's mounting point.

    ``pose`` = (x, y, yaw, pitch, roll) of the body as expressions of the plant state ``x``
    whose time derivative is ``xdot``; the board sits at (imu_mount_x, 0, imu_mount_z +
    mount_dz) in body axes from the axle centre (mount_dz: the knees' change of the leg).
    The accelerometer reads the specific force a - g (gravity + linear + tangential +
    centripetal acceleration of that point) in body axes; the gyro the body's angular
    velocity in body axes plus its zero-rate offset and that offset's in-run random walk.
    ``noise``: NWHITE standard normals, new each sample (the datasheet's noise density over
    the sampling bandwidth, robot.toml), then NWALK standard Wiener processes W(t) (unit
    variance per second, kept by the caller from its seed and started when cIMU's
    calibration ends): the bias moves by imu_gyro_bias_walk_dps_rts * W, so its variance
    after T s is sigma^2 T. The board is mounted tilted by (imu_pitch_bias_deg,
    imu_roll_bias_deg) against the body: both sensors read in its rotated axes, so every
    attitude estimate built on them (cIMU's, the attitude block's) reads the tilt plus that
    offset."""
    px, py, yaw, pitch, roll = pose
    Rm = _rot(yaw, pitch, roll)
    r = ca.vertcat(robot["imu_mount_x"], 0, robot["imu_mount_z"] + mount_dz)
    p = ca.vertcat(px, py, 0) + ca.mtimes(Rm, r)
    p_dot = ca.jtimes(p, x, xdot)
    acc = ca.jtimes(p_dot, x, xdot)
    # gravity in the ground's axes: tilted by ground_slope_deg about y (the ramp rises toward
    # +x), so on a ramp the sensors read the tilt against the true vertical
    slope = robot["ground_slope_deg"] * (math.pi / 180.0)
    f_body = ca.mtimes(Rm.T, acc + robot["gravity"] * ca.vertcat(ca.sin(slope), 0,
                                                                  ca.cos(slope)))
    # angular velocity: skew(w) = R^T R_dot
    Rdot = ca.reshape(ca.jtimes(ca.vec(Rm), x, xdot), 3, 3)
    W = ca.mtimes(Rm.T, Rdot)
    w_body = ca.vertcat(W[2, 1], W[0, 2], W[1, 0])
    mount = _rot(0, *mount_offset(robot))   # board -> body
    f_body, w_body = ca.mtimes(mount.T, f_body), ca.mtimes(mount.T, w_body)
    g0 = robot["gravity"]
    # per sample before the chip's DLPF: robot.toml's sigma is what the filtered words show
    sig_a = robot["imu_acc_noise_ug"] * 1e-6 * g0 * dlpf_noise_scale(robot, 1)  # m/s2
    sig_g = robot["imu_gyro_noise_dps"] * dlpf_noise_scale(robot, 0)
    lsb = robot["gyro_lsb_per_dps"]
    bias = (ca.vertcat(robot["imu_gyro_bias_x_dps"], robot["imu_gyro_bias_y_dps"],
                       robot["imu_gyro_bias_z_dps"])
            + robot["imu_gyro_bias_walk_dps_rts"] * noise[NWHITE:NRAW_NOISE])

    def word(v):
        return ca.fmin(ca.fmax(rnd(v), -32768), 32767)

    acc_raw = word((f_body + sig_a * noise[0:3]) * (robot["accel_lsb_per_g"] / g0))
    gyro_raw = word((w_body * (180 / math.pi) + bias + sig_g * noise[3:6]) * lsb)
    return acc_raw, gyro_raw


# --- the chips' digital low-pass filter -----------------------------------------------------
# Which chip is fitted is probed at run time (imu_selector.cpp: MPU9250 first, ICM20648 as
# the fallback), so the plant parameter imu_chip picks it per run (0 MPU-9250, 1 ICM-20648).
# Their begin() sets the DLPF: MPU9250.cpp CONFIG = MPU9250_GYRO_DLPF_41HZ (DLPF_CFG 3) and
# ACCEL_CONFIG2 |= MPU9250_ACCEL_DLPF_41HZ (A_DLPF_CFG 3); ICM20648.cpp GYRO_CONFIG_1 |=
# ICM20648_GYRO_BW_51HZ, ACCEL_CONFIG |= ICM20648_ACCEL_BW_50HZ (DLPFCFG 3 both). The
# datasheets' 3 dB bandwidths (Hz) of those settings, (gyro, accel):
#   MPU-9250 register map, CONFIG / ACCEL_CONFIG 2 tables: 41 Hz (delay 5.9 ms), 44.8 Hz
#   (delay 4.88 ms); ICM-20648 datasheet DLPF tables: 51.2 Hz, 50.4 Hz (no delay given).
DLPF_HZ = {0: (41.0, 44.8), 1: (51.2, 50.4)}


def dlpf_coefficients(f3db: float, fs: float) -> tuple[float, ...]:
    """(b0, b1, b2, a1, a2) of the model of a DLPF: a 2nd-order Butterworth low-pass at the
    datasheet's 3 dB bandwidth, bilinear with pre-warping at the library's sample rate ``fs``
    (the chip filters at 1 kHz inside; cIMU reads every 1/fs). Its group delay at DC is
    about sqrt(2) / (2 pi f3db): 5.5 ms at 41 Hz (datasheet 5.9 ms), 5.0 ms at 44.8 Hz (4.88
    ms). ``y[n] = b0 x[n] + b1 x[n-1] + b2 x[n-2] - a1 y[n-1] - a2 y[n-2]``."""
    K = ca.tan(math.pi * f3db / fs)
    n = 1 / (1 + math.sqrt(2) * K + K * K)
    b0 = K * K * n
    return b0, 2 * b0, b0, 2 * (K * K - 1) * n, (1 - math.sqrt(2) * K + K * K) * n


def _noise_gain(f3db: float, fs: float) -> float:
    """sqrt(sum h[n]^2) of that filter: white samples through it come out this much smaller."""
    b0, b1, b2, a1, a2 = (float(c) for c in dlpf_coefficients(f3db, fs))
    x1 = x2 = y1 = y2 = 0.0
    acc = 0.0
    for k in range(4000):
        x0 = 1.0 if k == 0 else 0.0
        y0 = b0 * x0 + b1 * x1 + b2 * x2 - a1 * y1 - a2 * y2
        acc += y0 * y0
        x2, x1, y2, y1 = x1, x0, y1, y0
    return math.sqrt(acc)


def _by_chip(robot: Robot, f):
    """f(chip) of the fitted chip (imu_chip 0 or 1; a symbol at run time)."""
    c = robot["imu_chip"]
    return (1 - c) * f(0) + c * f(1)


def dlpf_noise_scale(robot: Robot, sensor: int):
    """1 / noise gain of the fitted chip's DLPF for ``sensor`` (0 gyro, 1 accel): the white
    noise is drawn this much larger before the filter, so that the words the library reads
    have robot.toml's per-sample sigma (the datasheet's density over the DLPF's bandwidth)."""
    fs = update_hz(robot)
    return _by_chip(robot, lambda c: 1.0 / _noise_gain(DLPF_HZ[c][sensor], fs))


def dlpf_step(robot: Robot, s, acc_raw, gyro_raw):
    """One sample of both chips' DLPF on the raw words (transposed direct form II, two states
    per word in ``s``, CIMU's lpf* entries): (filtered words rounded to int16, next lpf
    states, lpf_on). The chip's filter runs from power-on, before begin() reads it: the
    first sample finds it settled on its input (``lpf_on`` 0 -> 1)."""
    fs = update_hz(robot)
    x = ca.vertcat(acc_raw, gyro_raw)
    z1 = s[CIMU.index("lpf1_ax"):CIMU.index("lpf1_ax") + 6]
    z2 = s[CIMU.index("lpf2_ax"):CIMU.index("lpf2_ax") + 6]
    on = s[CIMU.index("lpf_on")]
    ys, z1n, z2n = [], [], []
    for j in range(6):
        sensor = 1 if j < 3 else 0
        b0, b1, b2, a1, a2 = (_by_chip(robot, lambda c, k=k, sn=sensor: dlpf_coefficients(
            DLPF_HZ[c][sn], fs)[k]) for k in range(5))
        # settled on a constant input: y = x, z1 = (1 - b0) x, z2 = (b2 - a2) x
        za = ca.if_else(on > 0, z1[j], (1 - b0) * x[j])
        zb = ca.if_else(on > 0, z2[j], (b2 - a2) * x[j])
        y = b0 * x[j] + za
        z1n.append(b1 * x[j] - a1 * y + zb)
        z2n.append(b2 * x[j] - a2 * y)
        ys.append(y)
    words = ca.fmin(ca.fmax(ca.floor(ca.vertcat(*ys) + 0.5), -32768), 32767)
    return words, ca.vertcat(*z1n), ca.vertcat(*z2n), 1 + 0 * on


def _trunc_div(a, n):
    """C integer division (truncates toward zero)."""
    return ca.sign(a) * ca.floor(ca.fabs(a) / n)


def cimu_step(robot: Robot, s, acc_in, gyro_in, dt):
    """One sample of the fitted chip's DLPF (``dlpf_step``) on the sensor's words, then
    cIMU::update() (``library_step``) on the registers it fills. Returns (next state, rpy,
    gyroData, the register words: accRaw = accData x y z, gyroRaw x y z)."""
    words, z1n, z2n, on_n = dlpf_step(robot, s, acc_in, gyro_in)
    s_lib, rpy, gyro_data = library_step(s, words[0:3], words[3:6], dt)
    return ca.vertcat(s_lib[0:N_LIBRARY], z1n, z2n, on_n), rpy, gyro_data, words


def library_step(s, acc_raw, gyro_raw, dt):
    """One cIMU::update() (computeIMU) on the register words: during the first CAL_COUNT samples
    the gyro sums its readings (zero = sum >> 9) and the filter waits; after, the gyro is
    zeroed, averaged over 3 samples and dead-banded (gyroData); Madgwick's IMU update (beta
    0.1, gyro in deg/s, accelerometer normalised) integrates over the measured ``dt``.
    The sample that ends the calibration (the count reaching 0 in gyro_common()) is already
    fed to Madgwick, uncalibrated: computeIMU() tests ``calibratingG == 0`` after
    gyro_get_adc() decremented it.
    Returns (next state: the library's part, CIMU[:N_LIBRARY], then ``s``'s DLPF part
    unchanged; rpy deg [roll, pitch, yaw]; gyroData): IMU.cpp reports ``getYaw() - 180`` and
    MadgwickAHRS.h's getYaw() is ``yaw * 57.29578 + 180``, so rpy[2] is the filter's yaw."""
    q = s[0:4]
    h1, h2 = s[4:7], s[7:10]
    cal, gsum, gzero = s[10], s[11:14], s[14:17]
    calibrating = cal > 0
    gsum_n = ca.if_else(calibrating, gsum + gyro_raw, gsum)
    gzero_n = ca.if_else(calibrating, ca.floor(gsum_n / CAL_COUNT), gzero)
    cal_n = ca.if_else(calibrating, cal - 1, cal)
    adc = ca.if_else(calibrating, gyro_raw, gyro_raw - gzero)
    avg = _trunc_div(adc + h1 + h2, GYRO_TAPS)
    gyro_data = ca.if_else(ca.fabs(avg) <= GYRO_DEADBAND, 0 * avg, avg)
    h1_n, h2_n = adc, h1

    # Madgwick IMU update (gradient descent on the gravity direction)
    g = gyro_data * (2000.0 / 32768.0) * (math.pi / 180)  # gRes, then rad/s
    q0, q1, q2, q3 = q[0], q[1], q[2], q[3]
    qdot = 0.5 * ca.vertcat(-q1 * g[0] - q2 * g[1] - q3 * g[2],
                            q0 * g[0] + q2 * g[2] - q3 * g[1],
                            q0 * g[1] - q1 * g[2] + q3 * g[0],
                            q0 * g[2] + q1 * g[1] - q2 * g[0])
    a = acc_raw / ca.fmax(ca.norm_2(acc_raw), 1e-9)
    f = ca.vertcat(2 * (q1 * q3 - q0 * q2) - a[0], 2 * (q0 * q1 + q2 * q3) - a[1],
                   2 * (0.5 - q1 * q1 - q2 * q2) - a[2])
    J = ca.jacobian(ca.vertcat(2 * (q1 * q3 - q0 * q2), 2 * (q0 * q1 + q2 * q3),
                               2 * (0.5 - q1 * q1 - q2 * q2)), q)
    grad = ca.mtimes(J.T, f)
    gn = ca.norm_2(grad)
    step = ca.if_else(gn > 1e-12, grad / gn, 0 * grad)
    has_acc = ca.norm_2(acc_raw) > 0
    qdot = qdot - ca.if_else(has_acc, MADGWICK_BETA * step, 0 * step)
    qn = q + qdot * dt
    qn = qn / ca.norm_2(qn)
    q_out = ca.if_else(cal_n > 0, q, qn)
    p0, p1, p2, p3 = q_out[0], q_out[1], q_out[2], q_out[3]
    deg = 180 / math.pi
    rpy = ca.vertcat(ca.atan2(p0 * p1 + p2 * p3, 0.5 - p1 * p1 - p2 * p2) * deg,
                     ca.asin(ca.fmin(ca.fmax(-2 * (p1 * p3 - p0 * p2), -1), 1)) * deg,
                     ca.atan2(p1 * p2 + p0 * p3, 0.5 - p2 * p2 - p3 * p3) * deg)
    s_next = ca.vertcat(q_out, h1_n, h2_n, cal_n, gsum_n, gzero_n, s[N_LIBRARY:])
    return s_next, rpy, gyro_data


def cimu_boot_state() -> list[float]:
    """cIMU after begin() started: filter level (q = 1), calibration to run."""
    s = [0.0] * NCIMU
    s[0] = 1.0
    s[CIMU.index("cal")] = CAL_COUNT
    return s


def cimu_settled_state(robot: Robot, pitch: float = 0.0, roll: float = 0.0) -> list[float]:
    """cIMU long after start on a still robot: calibrated (zero = the gyro's offset in LSB),
    filter converged on the attitude the tilted board reads (yaw 0, as the filter starts);
    the chip's DLPF settles on its first input (lpf_on 0)."""
    s = [0.0] * NCIMU
    p_b, r_b = mount_offset(robot)
    s[0:4] = [float(v) for v in quat_from_euler(0.0, pitch + p_b, roll + r_b).full().ravel()]
    lsb = robot["gyro_lsb_per_dps"]
    for ax in "xyz":
        s[CIMU.index(f"gzero_{ax}")] = math.floor(robot[f"imu_gyro_bias_{ax}_dps"] * lsb + 0.5)
    return s


def quat_from_euler(yaw, pitch, roll):
    """z-y-x Euler angles (rad) -> quaternion (w, x, y, z); floats or CasADi."""
    cy, sy = ca.cos(yaw / 2), ca.sin(yaw / 2)
    cp, sp = ca.cos(pitch / 2), ca.sin(pitch / 2)
    cr, sr = ca.cos(roll / 2), ca.sin(roll / 2)
    return ca.vertcat(cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                      cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def cimu_reseat(s, pitch, roll):
    """The robot carried by hand to a new attitude: the gyro followed the motion, so the
    filter holds the new pitch and roll (its yaw kept), and the chip's DLPF settles on the
    new readings (lpf_on 0: carried slowly, the filter followed). Used when the emulator
    places it."""
    q0, q1, q2, q3 = s[0], s[1], s[2], s[3]
    yaw = ca.atan2(2 * (q1 * q2 + q0 * q3), 1 - 2 * (q2 * q2 + q3 * q3))
    return ca.vertcat(quat_from_euler(yaw, pitch, roll), s[4:NCIMU - 1], 0)
