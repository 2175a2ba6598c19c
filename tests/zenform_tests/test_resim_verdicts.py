"""`zenform resim`'s three verdicts on real logs (tests/data/README.md): identical, equal within
rounding (an older world that summed the disturbance another way), and differs (a world a
hair off: beyond rounding from the first tick, exit 1), with `--json` naming where."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from world.scenario.file import load_scenario
from zenform.cli import main
from zenform.logs.reader import load_run
from zenform.logs.resim import ROUNDING_ULPS, resimulate, tick_scales

DATA = Path(__file__).resolve().parents[1] / "data"
NOW = DATA / "point_63b980a.mcap"
BEFORE = DATA / "point_before_models_81ade67.mcap"


def _resim_json(capsys, *args: str) -> tuple[int, dict]:
    code = main(["resim", *args, "--json", "--quiet"])
    return code, json.loads(capsys.readouterr().out)


def test_identical_and_within_rounding_exit_0_and_say_so(capsys):
    code, out = _resim_json(capsys, str(NOW))
    assert code == 0 and out["verdict"] == "identical" and out["identical"] is True
    assert out["first_diff_tick"] is None and out["rounding_quantity"] == ""
    code, out = _resim_json(capsys, str(BEFORE))
    assert code == 0 and out["verdict"] == "within_rounding" and out["identical"] is False
    assert out["first_diff_tick"] is not None and out["beyond_rounding_tick"] is None
    assert out["rounding_quantity"] in ("position", "velocity") and 0 <= out["rounding_robot"] < 4
    assert 0 < out["rounding_ulps"] <= ROUNDING_ULPS and out["rounding_diff"] > 0
    assert main(["resim", str(BEFORE), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "equal within rounding, not bit for bit from tick" in text and f"robot {out['rounding_robot']}" in text


def test_a_world_a_hair_off_differs_beyond_rounding(capsys, tmp_path):
    # The sinusoid's amplitude one part in 10^12 off: every tick's velocity is off by ~5e-13 m/s,
    # hundreds of ulps of the tick's magnitudes, though the free run's largest gap is tiny.
    toml = (DATA / "point_before_models.toml").read_text()
    assert "amplitude_mps = 0.5\n" in toml
    off = tmp_path / "off.toml"
    off.write_text(toml.replace("amplitude_mps = 0.5\n", "amplitude_mps = 0.5000000000005\n"))
    res = resimulate(load_run(NOW, cmds=True), load_scenario(off))
    assert res.verdict == "differs" and res.beyond_rounding_tick == 0 and res.rounding_ulps > ROUNDING_ULPS
    assert res.max_vel_diff_mps < 1e-11
    code = main(["resim", str(NOW), "--scenario", str(off), "--quiet"])
    assert code == 1 and "differs from tick 0 (tick by tick from the logged states, beyond rounding from tick 0" \
        in capsys.readouterr().out


def test_a_velocity_rounds_relative_to_the_input_and_disturbance_it_adds_up():
    # A robot holding still against a 3 m/s wind: its velocity is ~0, its rounding that of 3 m/s.
    sc = load_scenario(DATA / "point_before_models.toml")
    u = np.array([[-3.0, 0.0]] * 4)
    still = np.zeros((4, 2))
    s = tick_scales(sc, u, (still,), (still,))
    assert s.vel_mps == 3.0 + 0.5 + 0.4  # |u| + the sinusoid's and the vortex's bounds
    assert s.pos_m == sc.dt_s * s.vel_mps
