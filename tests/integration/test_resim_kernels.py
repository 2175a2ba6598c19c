"""A lockstep log re-simulates bit for bit whatever BLAS kernel and numpy SIMD level the
machine picks (issue 23): one real `zenform run` (world, robots and recorder as processes)
of a scenario that exercises every disturbance kind, noise, omega0, the disturbance
observer and a speed limit (its robots points, then unicycles) is re-simulated by `zenform resim` in child processes under
each OPENBLAS_CORETYPE and each NPY_DISABLE_CPU_FEATURES this CPU lets numpy honour; every
one must give the log's bits. Under GLIBC_TUNABLES without FMA/AVX2 the C library's sin,
cos and atan2 pick other code paths (measured: other bits), which is a machine whose floating
point differs: resim must still find the log equal within rounding.

Setting these variables in the children of this test is the point of the test; the parent's
own are stripped from each child, so it passes whatever the suite runs under."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest

from tests.conftest import Procs, free_port

pytestmark = pytest.mark.integration

SCENARIO = """
name = "resim-kernels"
seed = 11
duration_s = 5.0
tick_hz = 50
mode = "lockstep"

[robots]
count = 5
initial = { kind = "random", half_width_m = 60.0, min_target_distance_m = 10.0, min_separation_m = 5.0 }

[formation]
kind = "uniform"
radius_m = 25.0

[control]
k_r = 1.0
k_theta = 1.0
omega0 = 0.2
k_w = 0.5
feedforward = "dob"
max_speed_mps = 20.0

[target]
kind = "circle"
radius_m = 5.0
rate_rad_s = 0.3

[[disturbances]]
kind = "sinusoid"
amplitude_mps = 0.5
frequency_hz = 0.3

[[disturbances]]
kind = "random"
amplitude_mps = 0.4
max_frequency_hz = 0.5

[[disturbances]]
kind = "vortex"
strength_mps = 0.4
core_radius_m = 20.0
centre_m = [3.0, -2.0]

[[disturbances]]
kind = "wind"
velocity_mps = [0.3, -0.1]

[sensing]
noise_std_m = 0.01
noise_std_mps = 0.01
"""

UNICYCLE = 'model = "unicycle"\noffset_m = 1.0\nmax_speed_mps = 40.0\nmax_turn_rate_rad_s = 1.5\n'
MODELS = {"point": SCENARIO, "unicycle": SCENARIO.replace("[formation]", UNICYCLE + "\n[formation]", 1)}

# Variables that pick a floating-point code path: stripped from every child, then set one at a time.
KNOBS = ("OPENBLAS_CORETYPE", "NPY_DISABLE_CPU_FEATURES", "GLIBC_TUNABLES")
CORETYPES = ("Haswell", "Sandybridge", "Zen", "SkylakeX")
NO_FMA = "glibc.cpu.hwcaps=-AVX2,-FMA,-AVX512F"

# What the child runs under: OpenBLAS's kernel, numpy's loops for arctan2 and sin, glibc's hwcaps level.
PROBE = r"""
import ctypes, glob, json, os, subprocess
import numpy
import numpy._core._multiarray_umath as m
info = m.__cpu_targets_info__
core = None
for lib in glob.glob(os.path.join(os.path.dirname(numpy.__file__), os.pardir, "numpy.libs", "*openblas*.so*")):
    dll = ctypes.CDLL(lib)
    for name in ("scipy_openblas_get_corename64_", "scipy_openblas_get_corename", "openblas_get_corename"):
        if hasattr(dll, name):
            f = getattr(dll, name); f.restype = ctypes.c_char_p; core = f().decode()
hwcaps = None
try:
    out = subprocess.run(["/lib64/ld-linux-x86-64.so.2", "--list-diagnostics"], capture_output=True, text=True,
                         timeout=30).stdout
    hwcaps = next((line.split("=", 1)[1] for line in out.splitlines() if line.startswith("dl_hwcaps_subdirs_active")), None)
except (OSError, subprocess.SubprocessError):
    pass
print(json.dumps({"openblas": core, "arctan2": info["arctan2"]["ddd"]["current"],
                  "sin": info["sin"]["dd"]["current"], "hwcaps": hwcaps}))
"""


def child_env(**knobs: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in KNOBS}
    return {**env, **knobs}


def numpy_feature_sets(procs: Procs) -> list[str]:
    """NPY_DISABLE_CPU_FEATURES values numpy honours here: each dispatch target this CPU has, alone
    and with every one above it, kept when numpy imports with it."""
    res = procs.run(argv=[sys.executable, "-c", "import json, numpy._core._multiarray_umath as m; "
                          "print(json.dumps([t for t in m.__cpu_dispatch__ if m.__cpu_features__.get(t)]))"],
                    env=child_env())
    assert res.returncode == 0, res.stderr
    found: list[str] = json.loads(res.stdout)
    candidates = {" ".join(found[i:]) for i in range(len(found))} | set(found)
    honoured = []
    for value in sorted(candidates):
        ok = procs.run(argv=[sys.executable, "-c", "import numpy"], env=child_env(NPY_DISABLE_CPU_FEATURES=value))
        if ok.returncode == 0 and not ok.stderr.strip():
            honoured.append(value)
    return honoured


@pytest.fixture(scope="module", params=sorted(MODELS))
def recorded(request, tmp_path_factory):
    """The real lockstep run's log, recorded in the suite's own environment (whatever it is)."""
    tmp = tmp_path_factory.mktemp("kernels")
    (tmp / "scenario.toml").write_text(MODELS[request.param])
    ps = Procs(tmp)
    try:
        res = ps.run("run", str(tmp / "scenario.toml"), "--out", str(tmp / "out"), "--summary-json",
                     str(tmp / "summary.json"), "--swarm", "kernels" + str(free_port()), "--quiet")
        assert res.returncode == 0, res.stderr
        summary = json.loads((tmp / "summary.json").read_text())
        assert summary["ticks"] == 250 and summary["deadline_misses"] == 0, summary
        yield Path(summary["log_path"])
    finally:
        ps.cleanup()


def probe(procs: Procs, env: dict[str, str]) -> dict:
    """What a child in `env` runs under (see PROBE)."""
    res = procs.run(argv=[sys.executable, "-c", PROBE], env=env)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


def resim(procs: Procs, log: Path, env: dict[str, str]) -> tuple[int, dict, dict]:
    """`zenform resim --json` and the probe, both in `env`: (exit code, its result, the probe's)."""
    res = procs.run("resim", str(log), "--json", "--quiet", env=env, timeout=180)
    assert res.stdout, res.stderr
    return res.returncode, json.loads(res.stdout), probe(procs, env)


def test_resim_is_bit_for_bit_under_every_blas_kernel_and_numpy_simd_level(procs, recorded):
    variants = [("as inherited", dict(os.environ)), ("none set", child_env())]
    variants += [(f"OPENBLAS_CORETYPE={c}", child_env(OPENBLAS_CORETYPE=c)) for c in CORETYPES]
    variants += [(f"NPY_DISABLE_CPU_FEATURES={v}", child_env(NPY_DISABLE_CPU_FEATURES=v))
                 for v in numpy_feature_sets(procs)]
    seen = {}
    for label, env in variants:
        code, result, probe = resim(procs, recorded, env)
        seen[label] = probe
        assert (code, result["verdict"], result["identical"]) == (0, "identical", True), (label, probe, result)
        assert result["ticks"] == 250 and result["max_pos_diff_m"] == 0.0 and result["max_vel_diff_mps"] == 0.0
    print(json.dumps(seen, indent=1))  # what each child ran under (pytest -s shows it)
    # The children did run under other code paths (where the CPU and numpy offer them):
    cores = {seen[f"OPENBLAS_CORETYPE={c}"]["openblas"] for c in CORETYPES}
    if None not in cores:
        assert {"Haswell", "Sandybridge"} <= cores, cores
    loops = {p["arctan2"] for label, p in seen.items() if label.startswith("NPY_")} | {seen["none set"]["arctan2"]}
    if any(label.startswith("NPY_") for label in seen) and seen["none set"]["arctan2"] != "baseline(X86_V2)":
        assert len(loops) >= 2, seen


def test_resim_holds_within_rounding_where_the_c_library_takes_other_code_paths(procs, recorded):
    base = probe(procs, child_env())
    code, result, ran = resim(procs, recorded, child_env(GLIBC_TUNABLES=NO_FMA))
    if ran["hwcaps"] is None or ran["hwcaps"] == base["hwcaps"]:
        pytest.skip(f"glibc here does not take {NO_FMA} (hwcaps {ran['hwcaps']})")
    print(json.dumps(result, indent=1))
    # Another libm code path: bit for bit or not, never beyond rounding, tick by tick.
    assert code == 0 and result["verdict"] in ("identical", "within_rounding"), result
    assert result["beyond_rounding_tick"] is None and result["rounding_ulps"] <= 64, result
