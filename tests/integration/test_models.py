"""Robot models end to end (issue 18): `zenform run` of the shipped unicycle and double-integrator
scenarios with one OS process per robot over real Zenoh, checked against the one-process reference
run and resimulated bit for bit; a relay computes a unicycle's senses as the world does; bad model
keys are one line and exit code 2 before anything starts."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from protocol import Keys, WorldState
from tests.conftest import SCENARIOS, free_port, processes_matching
from tests.integration.mcaplog import read_log
from world import load_scenario, reference_run

pytestmark = pytest.mark.integration


def _run(procs, tmp: Path, scenario: str, swarm: str, *extra: str) -> tuple[dict, Path]:
    summary_path = tmp / "summary.json"
    res = procs.run("run", str(SCENARIOS / scenario), "--out", str(tmp / "out"), "--summary-json", str(summary_path),
                    "--swarm", swarm, "--quiet", *extra, timeout=400)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "Traceback" not in res.stderr
    assert not processes_matching(swarm), "a process of the run outlived it"
    summary = json.loads(summary_path.read_text())
    return summary, Path(summary["log_path"])


@pytest.mark.parametrize("scenario", ["unicycle_circle.toml", "double_integrator_disturbed.toml"])
def test_shipped_model_scenarios_converge_as_the_reference_and_resim(procs, tmp_path, swarm, scenario):
    """The bounds on the one-process reference over the scenario's whole 30 s (the model scenarios
    converge at about 25 s); the distributed run equals that reference exactly over its first 10 s
    (1,000 lockstep ticks, the same code every tick) and its log resims bit for bit. The whole 30 s
    with real processes is run, with a world killed on the way, by
    test_a_killed_world_resumes_the_models_state_and_both_logs_resim below."""
    full, _ = reference_run(load_scenario(SCENARIOS / scenario))
    assert full["convergence_time_s"] is not None, full
    assert full["radial_error_max_m"] < 0.01 and full["spacing_error_max_rad"] < 1e-3, full
    assert full["order_violations"] == 0, full
    summary, log = _run(procs, tmp_path, scenario, swarm, "--duration", "10")
    assert summary["order_violations"] == 0 and summary["deadline_misses"] == 0, summary
    assert summary["rejected_messages"] == 0, summary
    model = {"unicycle_circle.toml": "unicycle", "double_integrator_disturbed.toml": "double_integrator"}[scenario]
    assert summary["robot_model"]["model"] == model, summary  # the summary (and what `run` prints) names it
    reference, _ = reference_run(load_scenario(SCENARIOS / scenario, duration_s=10.0))
    for key, value in reference.items():
        assert summary[key] == value, key  # the distributed run computes exactly the one-process one
    res = procs.run("resim", str(log), "--quiet", timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "reproduces bit for bit" in res.stdout


@pytest.mark.parametrize("scenario", ["unicycle_circle.toml", "double_integrator_disturbed.toml"])
def test_replay_into_world_reproduces_a_model_run(procs, tmp_path, swarm, scenario):
    """The logged commands (v, ω or an acceleration) as puppets drive a fresh world to the same states."""
    _summary, log = _run(procs, tmp_path, scenario, swarm, "--duration", "2")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["--connect", endpoint, "--swarm", swarm]
    procs.start("router", "--listen", endpoint, name="router")
    again = tmp_path / "again.mcap"
    recorder = procs.start("record", *common, "-o", str(again), name="rec")
    puppets = procs.start("replay", str(log), "--into-world", "--connect", endpoint, name="puppets")
    world = procs.start("world", str(SCENARIOS / scenario), "--duration", "2", *common, "--wait-recorder",
                        name="world")
    assert world.wait(120) == 0
    procs.stop(puppets)
    procs.stop(recorder)
    key = Keys(swarm).world_state
    original = [WorldState.decode(p) for p in read_log(log)[key]]
    replayed = [WorldState.decode(p) for p in read_log(again)[key]]
    assert len(replayed) == len(original) == 201
    for a, b in zip(original, replayed, strict=True):
        assert a.pos.tobytes() == b.pos.tobytes() and a.vel.tobytes() == b.vel.tobytes()
        assert (a.heading is None) == (b.heading is None)
        assert a.heading is None or a.heading.tobytes() == b.heading.tobytes()


def test_a_relay_senses_unicycles_as_the_world_does(procs, tmp_path, swarm):
    summary, _ = _run(procs, tmp_path, "unicycle_circle.toml", swarm, "--relay", "--duration", "3")
    reference, _ = reference_run(load_scenario(SCENARIOS / "unicycle_circle.toml", duration_s=3.0))
    for key, value in reference.items():
        assert summary[key] == value, key


# test_bad_model_keys_are_one_line_and_exit_2 and test_a_double_integrator_too_weak_for_its_disturbance_is_refused:
# tests/zenform_tests/test_cli_errors.py (in-process).


@pytest.mark.parametrize("scenario, stem", [("unicycle_circle.toml", "unicycle-circle"),
                                            ("double_integrator_disturbed.toml", "double-integrator-disturbed")])
def test_a_killed_world_resumes_the_models_state_and_both_logs_resim(procs, tmp_path, swarm, scenario, stem):
    """The world is SIGKILLed at tick 600 or later; the new one takes over with the headings (a
    unicycle) or velocities (a double integrator) of the last logged state."""
    import numpy as np

    from tests.integration.test_resume import _finish, _kill_world_at, _start_run
    from zenform.logs.reader import load_run
    from zenform.logs.resim import resimulate

    p, out = _start_run(procs, tmp_path, SCENARIOS / scenario, swarm)
    first_log = out / f"{stem}.mcap"
    _kill_world_at(swarm, first_log, 600)
    summary, stderr = _finish(procs, p, tmp_path, swarm)
    assert "the world died (exit code -9)" in stderr
    assert summary["ticks"] == 3000 and summary["convergence_time_s"] is not None, summary
    assert summary["radial_error_max_m"] < 0.01 and summary["spacing_error_max_rad"] < 1e-3, summary
    assert summary["order_violations"] == 0
    a, b = load_run(out / f"{stem}.mcap", cmds=True), load_run(out / f"{stem}.resumed-1.mcap", cmds=True)
    assert b.states[0].tick == a.states[-1].tick >= 600
    assert np.array_equal(a.states[-1].pos, b.states[0].pos) and np.array_equal(a.states[-1].vel, b.states[0].vel)
    if a.states[-1].heading is not None:
        assert np.array_equal(a.states[-1].heading, b.states[0].heading)
    for run in (a, b):
        res = resimulate(run)
        assert res.identical, (run.path, res)
