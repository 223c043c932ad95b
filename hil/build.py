"""Build the emulated OpenCR: the firmware's own C sources (the rendered sketch's portable
core, generated controllers and protocol codec) compiled natively against the emulation HAL
(firmware/hal/emu), plus the plant generated from hil/plant/ into C (double).

    b = build_emulator()                    # -> EmuBuild(path=build/emu/libbalbot_emu.so, ...)
    b = build_emulator(kind="selftest", sanitize=True)   # ASan + UBSan driver executable
    b = build_emulator(kind="fuzz")         # libFuzzer target (clang)

Nothing is re-implemented in Python: the emulator runs the very files the sketch compiles
(``EmuBuild.firmware_inputs`` lists them with their SHA-256, for the test that says so).
A build is skipped when the manifest's key (every input's content, the compiler and flags)
is unchanged.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from balbot.codegen.robot import Robot, load

from balbot.paths import FIRMWARE_DIR, PACKAGE_ROOT, build_dir

__all__ = ["EmuBuild", "BuildError", "build_emulator", "render_plant", "firmware_sources",
           "REPO", "EMU_DIR"]

REPO = PACKAGE_ROOT
EMU_DIR = FIRMWARE_DIR / "hal" / "emu"
CORE_DIR = FIRMWARE_DIR / "core"
BUILD_DIR = build_dir() / "emu"

WARN = ["-std=c11", "-Wall", "-Wextra", "-Werror"]
SANITIZE = ["-fsanitize=address,undefined", "-fno-sanitize-recover=undefined",
            "-fno-omit-frame-pointer", "-g"]
DRIVERS = {"lib": None, "selftest": "emu_selftest.c", "fuzz": "fuzz_link.c"}
LIB_SPEED = ["-O3", "-fno-math-errno", "-fno-plt", "-flto"]


class BuildError(RuntimeError):
    """A generation or compile step failed (the message carries the compiler output)."""


@dataclass(frozen=True)
class FirmwareSources:
    """The portable firmware C sources of a rendered sketch and the folders they include."""

    sources: list[Path]
    include_dirs: list[Path]
    sketch_dir: Path | None = None


@dataclass(frozen=True)
class EmuBuild:
    path: Path                                   # the shared library or executable
    kind: str
    sanitize: bool
    firmware_inputs: dict[str, str] = field(default_factory=dict)  # name -> sha256
    inputs: dict[str, str] = field(default_factory=dict)           # every C input -> sha256
    nx: int = 0


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# Where a fallen body lies (the plant has no body-ground contact): the offline simulation
# stops at 80 degrees ("on the ground"); the emulator holds the body there.
GROUND_PITCH_RAD = 1.3962634015954636


def _plant_state_names() -> list[str]:
    from balbot.hil import plant

    return list(getattr(plant, "STATE", []))


def render_plant(robot: Robot, outdir: Path, *, runtime: bool = True) -> tuple[list[Path], int]:
    """Generate the plant (plant_step, sensors, truth) into C double plus the glue that puts
    it behind firmware/hal/emu/emu_plant.h. Returns the C sources and nx.

    ``runtime``: the plant takes hil.plant.RUNTIME as the vector ``p`` at run time (one
    library for every robot that differs only in those); False folds ``robot``'s values in
    (the reference the run-time path is tested against)."""
    import casadi as ca
    from balbot.codegen.c_backend import generate_c, signature
    from balbot.common.truth_layout import TRUTH
    from balbot.hil.plant import (
        RUNTIME,
        build_plant,
        check_runtime_plant,
        imu,
        initial_state,
        plant_params,
    )

    state = _plant_state_names()

    outdir.mkdir(parents=True, exist_ok=True)
    # common subexpressions shared (the RK4 stages repeat the parameters' terms): the same
    # operations on the same values, ~20 % fewer of them
    fns = {k: ca.Function(f.name(), f.sx_in(), f.call(f.sx_in()), f.name_in(), f.name_out(),
                          {"cse": True})
           for k, f in build_plant(robot, runtime=runtime).items()}
    if runtime:
        try:
            check_runtime_plant(robot, fns)
        except ValueError as exc:
            raise BuildError(str(exc)) from None
    chosen = [fns["plant_step"], fns["sensors"], fns["truth"], fns["supply"], fns["imu_raw"],
              fns["cimu_step"], fns["cimu_reseat"]]
    _h, c = generate_c(chosen, outdir, "balbot_plant", real="double")
    nx = int(fns["plant_step"].size1_in(0))
    sigs = {f.name(): signature(f) for f in chosen}
    # Glue: call each generated function with the inputs it declares, by name, so the plant
    # may take (x, u, d, noise) in any subset / order.
    avail = {"x": "x", "u": "u", "d": "d", "noise": "noise", "p": "p"}

    def call(name: str, outs: Sequence[str], names: dict[str, str] | None = None) -> str:
        sig = sigs[name]
        args = []
        have = names or avail
        for arg, _n in sig.inputs:
            if arg not in have:
                raise BuildError(f"plant function {name}: unknown input {arg!r}")
            args.append(have[arg])
        if len(sig.outputs) != len(outs):
            raise BuildError(f"plant function {name}: expected outputs {list(outs)}, "
                             f"got {[o for o, _ in sig.outputs]}")
        return f"  {sig.c_name}({', '.join(args + list(outs))});\n  return 0;"

    sizes = {"imu": 5, "wheel_vel": 2, "wheel_ticks": 2, "knee_ticks": 2, "truth": 8,
             "supply_v": 1, "acc_raw": 3, "gyro_raw": 3, "cimu_next": imu.NCIMU, "rpy": 3,
             "gyro_data": 3, "raw_words": 6}
    for name in ("sensors", "truth", "supply", "imu_raw", "cimu_step", "cimu_reseat"):
        for o, n in sigs[name].outputs:
            if sizes.get(o) != n:
                raise BuildError(f"plant function {name}: output {o}[{n}] is not what the "
                                 f"emulator expects ({sizes.get(o)})")
    glue = outdir / "emu_plant_glue.c"
    cimu_boot = ", ".join(repr(v) for v in imu.cimu_boot_state())
    cimu_args = {"cimu": "s", "acc": "acc", "gyro": "gyro", "dt": "&dt", "p": "p"}
    x0 = ", ".join(repr(float(v)) for v in initial_state(robot))
    p0 = ", ".join(repr(float(v)) for v in plant_params(robot))
    text = f"""/* GENERATED by hil/build.py: emu_plant.h over the generated plant (nx = {nx}). */
#include "emu_plant.h"
#include "balbot_plant.h"

/* the record's truth is common/truth_layout.py's TRUTH, in its order */
_Static_assert(EMU_TRUTH_N == {len(TRUTH)}, "emu.h: EMU_TRUTH_N != len(common.truth_layout.TRUTH)");

/* the C world fills the raw IMU noise as hil.plant.imu lays it out */
_Static_assert(EMU_PLANT_NRAW_NOISE == {imu.NRAW_NOISE}, "emu_plant.h: imu.NRAW_NOISE");
_Static_assert(EMU_PLANT_NWHITE_NOISE == {imu.NWHITE}, "emu_plant.h: imu.NWHITE");
_Static_assert(EMU_CIMU_MAX >= {imu.NCIMU}, "emu_plant.h: EMU_CIMU_MAX < imu.NCIMU");

int emu_plant_nx(void) {{ return {nx}; }}

/* for the C-only drivers: initial_state(robot) (upright at rest) and robot.toml's rates */
const double emu_plant_x0[{nx}] = {{{x0}}};
const unsigned emu_plant_dt_us = {int(round(1e6 / robot["plant_rate_hz"]))}u;
const unsigned emu_plant_latency_us = {int(round(robot["actuation_latency"] * 1e6))}u;
const int emu_plant_pitch_index = {state.index("pitch") if "pitch" in state else -1};
const int emu_plant_pitch_rate_index = {state.index("dpitch") if "dpitch" in state else -1};
const double emu_plant_ground_pitch_rad = {GROUND_PITCH_RAD!r};

/* the run-time plant parameters (hil.plant.RUNTIME) and this robot's values of them */
const int emu_plant_np = {len(RUNTIME)};
const int emu_plant_p_used = {int(runtime)};
const double emu_plant_p0[{len(RUNTIME)}] = {{{p0}}};
const char emu_plant_param_names[] = "{",".join(RUNTIME)}";

int emu_plant_step(const double *x, const double *u, const double *d, const double *p,
                   double *x_next) {{
  (void)u; (void)d; (void)p;
{call("plant_step", ["x_next"])}
}}

int emu_plant_sensors(const double *x, const double *u, const double *d, const double *noise,
                      const double *p, double imu[5], double wheel_vel[2],
                      double wheel_ticks[2], double knee_ticks[2]) {{
  (void)u; (void)d; (void)noise; (void)p;
{call("sensors", ["imu", "wheel_vel", "wheel_ticks", "knee_ticks"])}
}}

int emu_plant_truth(const double *x, const double *u, const double *d, const double *p,
                    double truth[8]) {{
  (void)u; (void)d; (void)p;
{call("truth", ["truth"])}
}}

int emu_plant_supply(const double *x, const double *u, const double *d, const double *p,
                     double supply_v[1]) {{
  (void)u; (void)d; (void)p;
{call("supply", ["supply_v"])}
}}

/* the raw IMU words at the mounting point and OpenCR's IMU library (cIMU) on them */
const int emu_plant_ncimu = {imu.NCIMU};
const double emu_plant_cimu_boot[{imu.NCIMU}] = {{{cimu_boot}}};
const unsigned emu_plant_imu_period_us = {int(round(1e6 / imu.update_hz(robot)))}u;
const unsigned emu_plant_imu_cal_index = {imu.CIMU.index("cal")}u;

int emu_plant_imu_raw(const double *x, const double *u, const double *d, const double *noise,
                      const double *p, double acc[3], double gyro[3]) {{
  (void)u; (void)d; (void)noise; (void)p;
{call("imu_raw", ["acc", "gyro"], {"x": "x", "u": "u", "d": "d", "raw_noise": "noise",
                                   "p": "p"})}
}}

int emu_plant_cimu_step(const double *s, const double acc[3], const double gyro[3], double dt,
                        const double *p, double *s_next, double rpy[3], double gyro_data[3],
                        double raw_words[6]) {{
  (void)p;
{call("cimu_step", ["s_next", "rpy", "gyro_data", "raw_words"], cimu_args)}
}}

int emu_plant_cimu_reseat(const double *s, double pitch, double roll, const double *p,
                          double *s_next) {{
  (void)p;
{call("cimu_reseat", ["s_next"], {"cimu": "s", "pitch": "&pitch", "roll": "&roll", "p": "p"})}
}}
"""
    if not glue.exists() or glue.read_text() != text:
        glue.write_text(text)
    return [Path(c), glue], nx


def _board_file(path: Path) -> bool:
    """The OpenCR board layer (hal_opencr.*): the one part the emulator replaces."""
    return "opencr" in path.name or "opencr" in path.parts


def firmware_sources(robot: Robot, outdir: Path) -> FirmwareSources:
    """Render the firmware sketch (the firmware generator, as `balbot gen` does) and return
    its portable sources: everything in the sketch's src/ but the OpenCR board layer."""
    try:
        from balbot.codegen.firmware import render_sketch  # the firmware engineer's generator
    except ImportError as exc:
        raise BuildError(f"the firmware generator is not available yet ({exc})") from None
    sketch = Path(render_sketch(robot, outdir))
    src = sketch / "src" if (sketch / "src").is_dir() else sketch
    sources = sorted(p for p in src.rglob("*.c") if not _board_file(p))
    if not sources:
        raise BuildError(f"{src}: the rendered sketch has no C sources")
    incs = sorted({p.parent for p in src.rglob("*.h") if not _board_file(p)})
    return FirmwareSources(sources, incs, sketch)


def _compiler(kind: str) -> str:
    cc = os.environ.get("CC")
    if kind == "fuzz":
        cc = shutil.which("clang")
        if not cc:
            raise BuildError("the fuzz target needs clang (apt-get install clang)")
        if fuzzer_runtime(cc) is None:
            raise BuildError("clang has no libFuzzer runtime (libclang_rt.fuzzer): "
                             f"apt-get install libclang-rt-{clang_major(cc)}-dev")
    cc = cc or shutil.which("cc") or shutil.which("gcc")
    if not cc:
        raise BuildError("no C compiler found (set CC)")
    return cc


def clang_major(cc: str = "clang") -> str:
    """The major version of ``cc`` (``clang --version``: "Debian clang version 14.0.6")."""
    out = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout
    m = re.search(r"clang version (\d+)", out)
    return m.group(1) if m else "N"


def fuzzer_runtime(cc: str = "clang") -> Path | None:
    """clang's libFuzzer runtime archive, or None when its libclang-rt package is missing."""
    rt = subprocess.run([cc, "-print-file-name=libclang_rt.fuzzer-x86_64.a"],
                        capture_output=True, text=True).stdout.strip()
    return Path(rt) if Path(rt).is_file() else None


def _run(cmd: list[str]) -> None:
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise BuildError(f"{' '.join(cmd)}\n{r.stdout}{r.stderr}")


def build_emulator(robot: Robot | None = None, out: Path | None = None, *, kind: str = "lib",
                   sanitize: bool = False, plant_robot: Robot | None = None,
                   core: FirmwareSources | None = None,
                   core_provider: Callable[[Robot, Path], FirmwareSources] | None = None,
                   jobs: int = 2, baked_plant: bool = False) -> EmuBuild:
    """Generate and compile one variant (``kind``: lib, selftest, fuzz). The firmware is
    generated from ``robot``, the simulated robot from ``plant_robot`` (default the same:
    give it overrides for a plant the controllers were not designed for).

    The plant takes its run-time parameters (hil.plant.RUNTIME) from the world at run time
    (``World`` passes ``plant_params(plant_robot)``): only ``plant_robot``'s compile-time
    parameters (hil.plant.COMPILE_TIME, or a different description) give it a library of
    its own, so every robot of a sweep shares one. The library's built-in values of ``p``
    (for the C-only drivers) are ``robot``'s. ``baked_plant``: fold ``plant_robot``'s
    values into the code instead (a library per plant; the reference for the tests)."""
    from balbot.hil.plant import compiled_robot

    if kind not in DRIVERS:
        raise BuildError(f"kind must be one of {sorted(DRIVERS)}, got {kind!r}")
    robot = robot or load()
    out = Path(out) if out else BUILD_DIR
    plant_robot = plant_robot or robot
    if not baked_plant:
        plant_robot = compiled_robot(plant_robot, robot)
    gen = out / f"gen-{robot.digest()}"
    plant_dir = gen / ("plant" if plant_robot.digest() == robot.digest() and not baked_plant
                       else f"plant-{'baked-' if baked_plant else ''}{plant_robot.digest()}")
    plant_src, nx = render_plant(plant_robot, plant_dir, runtime=not baked_plant)
    if core is None:
        core = (core_provider or firmware_sources)(robot, gen / "firmware")
    # every C file of the emulator's folder, but the drivers (main()s) other kinds add
    emu_src = sorted(p for p in EMU_DIR.glob("*.c") if p.name not in DRIVERS.values())
    if DRIVERS[kind]:
        emu_src.append(EMU_DIR / DRIVERS[kind])
    sources = [*core.sources, *emu_src, *plant_src]
    include_dirs = [*core.include_dirs, CORE_DIR, EMU_DIR, plant_dir]

    cc = _compiler(kind)
    flags = [*WARN, "-I" + str(EMU_DIR)] + [f"-I{d}" for d in include_dirs]
    if kind == "fuzz":
        flags += ["-O1", "-g", "-fsanitize=fuzzer,address,undefined",
                  "-fno-sanitize-recover=undefined"]
    else:
        flags += ["-O2"] + (SANITIZE if sanitize else [])
    if kind == "lib":
        # calls inside the library bind to it (no PLT hops, inlining across its globals): the
        # same code, ~10 % faster; ctypes still finds every exported symbol
        flags += ["-fPIC", "-fno-semantic-interposition"]
        if not sanitize:
            # the plant's RK4 and the world's loop across files (LTO), libm called through
            # the GOT, sqrt inline (no errno to set): ~7 % faster, every result bit for bit
            # the same (no reassociation or contraction: not -ffast-math; no -march: the
            # cached library runs on any x86-64)
            flags += LIB_SPEED
    flags += os.environ.get("BALBOT_EMU_CFLAGS", "").split()   # e.g. local experiments
    headers = {h for d in include_dirs for h in Path(d).glob("*.h")}
    inputs = {str(p): _sha256(p) for p in sorted({*sources, *headers})}
    key = hashlib.sha256(json.dumps([cc, flags, inputs], sort_keys=True).encode()).hexdigest()
    tag = f"{kind}{'-san' if sanitize else ''}"
    if plant_dir.name != "plant":
        tag += "-" + plant_dir.name
    name = {"lib": "libbalbot_emu.so", "selftest": "emu_selftest", "fuzz": "fuzz_link"}[kind]
    target = out / tag / name
    manifest = out / tag / "manifest.json"
    fw_files = [*core.sources, *(h for d in core.include_dirs for h in sorted(Path(d).glob("*.h"))
                                 if not _board_file(h))]
    firmware_inputs = {str(p.relative_to(core.sketch_dir) if core.sketch_dir else p.name):
                       _sha256(p) for p in fw_files}
    result = EmuBuild(target, kind, sanitize, firmware_inputs, inputs, nx)
    if target.exists() and manifest.exists():
        try:
            if json.loads(manifest.read_text()).get("key") == key:
                return result
        except json.JSONDecodeError:
            pass
    objdir = out / tag / "obj"
    objdir.mkdir(parents=True, exist_ok=True)
    objs = _compile_all(cc, flags, sources, objdir, jobs)
    # link beside the target, then rename: a running emulator that has the old library
    # mapped keeps its inode instead of seeing the file rewritten under it
    tmp = target.with_name(f".{target.name}.{os.getpid()}")
    link = [cc, *flags, "-o", str(tmp), *map(str, objs), "-lm"]
    if kind == "lib":
        link[1:1] = ["-shared", "-Wl,-Bsymbolic"]
    _run(link)
    os.replace(tmp, target)
    manifest.write_text(json.dumps({
        "key": key, "kind": kind, "sanitize": sanitize, "compiler": cc, "flags": flags,
        "nx": nx, "inputs": inputs, "firmware_inputs": firmware_inputs,
        "sketch": str(core.sketch_dir) if core.sketch_dir else None,
    }, indent=1))
    return result


def _compile_all(cc: str, flags: list[str], sources: Iterable[Path], objdir: Path,
                 jobs: int) -> list[Path]:
    objs, pending, failed = [], [], []
    for src in sources:
        obj = objdir / (hashlib.sha1(str(src).encode()).hexdigest()[:8] + "_" + src.stem + ".o")
        objs.append(obj)
        pending.append([cc, *flags, "-c", str(src), "-o", str(obj)])
    running: list[tuple[list[str], subprocess.Popen[str]]] = []
    while pending or running:
        while pending and len(running) < max(1, jobs):
            cmd = pending.pop(0)
            running.append((cmd, subprocess.Popen(cmd, stdout=subprocess.PIPE,
                                                  stderr=subprocess.STDOUT, text=True)))
        cmd, proc = running.pop(0)
        output, _ = proc.communicate()
        if proc.returncode != 0:
            failed.append(f"{' '.join(cmd)}\n{output}")
    if failed:
        raise BuildError("\n".join(failed))
    return objs
